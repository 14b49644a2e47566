"""Experimenter authentication: argon2 passwords, server-side sessions, CSRF, rate limits.

Decisions, and why:
- Passwords: argon2id through argon2-cffi with its RFC 9106 defaults; an unknown username
  still costs one verification (against a dummy hash), so timing does not reveal accounts.
- Sessions: a 256-bit random token in an ``HttpOnly``, ``SameSite=Strict`` cookie (``Secure``
  when ``LFD_COOKIE_SECURE`` is set, i.e. behind TLS), scoped to ``/api/admin``. The database
  keeps only its SHA-256, so a database copy cannot be replayed as a login. Sessions expire
  after 12 h, or 2 h without a request; logout revokes the row.
- CSRF: every state-changing request (anything but GET/HEAD/OPTIONS) must carry
  ``X-CSRF-Token`` equal to HMAC-SHA256(session token, "csrf") — a token bound to the
  session, handed to the page by the login answer and ``GET /api/admin/session``. A
  cross-site page can neither read it nor (SameSite=Strict) send the cookie; a present
  ``Origin`` header must also match the request's own host.
- Rate limits: per username in the database (5 failures in 15 min lock that username for
  the rest of the window, surviving restarts); per client address in memory (30 failures
  in 15 min), because an IP address is personal data and never goes into the database.
- Deny by default: the API router carries :func:`require_admin` as a router-level
  dependency, so a route added later is protected without anyone remembering to. A
  participant's cookie is answered 403: participant links never grant dashboard access.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Annotated
from urllib.parse import urlsplit

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError
from fastapi import Depends, Request, Response
from sqlalchemy.orm import Session

from lfd_study.api.admin import repository as repo
from lfd_study.api.deps import SettingsDep, get_session
from lfd_study.api.settings import ApiSettings
from lfd_study.db.admin_models import AdminSession, ExperimenterAccount
from lfd_study.db.models import utcnow
from lfd_study.study.errors import AppError, Conflict, Forbidden, InvalidInput, NotAuthenticated
from lfd_study.study.kernel.audit import audit

SESSION_COOKIE = "lfd_admin_session"
COOKIE_PATH = "/api/admin"
CSRF_HEADER = "X-CSRF-Token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
SESSION_LIFETIME = dt.timedelta(hours=12)
IDLE_TIMEOUT = dt.timedelta(hours=2)
TOUCH_EVERY = dt.timedelta(seconds=60)
LOGIN_WINDOW = dt.timedelta(minutes=15)
MAX_FAILURES_PER_USERNAME = 5
MAX_FAILURES_PER_CLIENT = 30
USERNAME_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")

_hasher = PasswordHasher()
_dummy_hash: str | None = None


#: The request's unit of work, committed *before* the response is sent (FastAPI's default
#: "request" scope would commit after it: the browser could hear of a write that then failed,
#: and a streamed download would hold SQLite's write lock while it streams).
AdminSessionDep = Annotated[Session, Depends(get_session, scope="function")]


class TooManyAttempts(AppError):  # noqa: N818
    status_code = 429
    code = "too_many_attempts"


@dataclass(frozen=True)
class AdminIdentity:
    account_id: int
    username: str
    session_id: int
    csrf_token: str
    expires_at: dt.datetime

    @property
    def actor(self) -> str:
        """How the audit log names this experimenter."""
        return f"admin:{self.username}"


# ------------------------------------------------------------------------------- passwords


def hash_password(password: str) -> str:
    return _hasher.hash(password)


def _verify(password_hash: str, password: str) -> bool:
    try:
        return _hasher.verify(password_hash, password)
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def _spend_dummy_verification(password: str) -> None:
    global _dummy_hash
    if _dummy_hash is None:
        _dummy_hash = _hasher.hash(secrets.token_urlsafe(16))
    _verify(_dummy_hash, password)


def check_username(username: str) -> str:
    if not 1 <= len(username) <= 64 or not set(username) <= USERNAME_CHARS:
        raise InvalidInput("a username is 1–64 letters, digits, '.', '_' or '-'")
    return username


def create_account(session: Session, username: str, password: str) -> ExperimenterAccount:
    """A new experimenter (the CLI's ``admin create-user``); services never commit."""
    check_username(username)
    if len(password) < 10:
        raise InvalidInput("a password needs at least 10 characters")
    if repo.account_by_username(session, username) is not None:
        raise Conflict(f"user {username!r} exists already")
    account = ExperimenterAccount(username=username, password_hash=hash_password(password))
    session.add(account)
    session.flush()
    audit(session, "cli", "admin.create_user", username=username)
    return account


def set_password(session: Session, username: str, password: str) -> None:
    if len(password) < 10:
        raise InvalidInput("a password needs at least 10 characters")
    account = repo.account_by_username(session, username)
    if account is None:
        raise InvalidInput(f"no user {username!r}")
    account.password_hash = hash_password(password)
    account.password_changed_at = utcnow()
    repo.revoke_sessions_of(session, account.id)
    audit(session, "cli", "admin.set_password", username=username)


# ---------------------------------------------------------------------------- rate limits


class ClientLimiter:
    """Failed logins per client address, in memory only (addresses are personal data)."""

    def __init__(
        self, max_failures: int = MAX_FAILURES_PER_CLIENT, window: dt.timedelta = LOGIN_WINDOW
    ):
        self.max_failures = max_failures
        self.window_s = window.total_seconds()
        self._failures: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def _prune(self, key: str, now: float) -> deque[float]:
        q = self._failures.setdefault(key, deque())
        while q and now - q[0] > self.window_s:
            q.popleft()
        return q

    def blocked(self, key: str) -> bool:
        with self._lock:
            return len(self._prune(key, time.monotonic())) >= self.max_failures

    def fail(self, key: str) -> None:
        with self._lock:
            now = time.monotonic()
            self._prune(key, now).append(now)
            if len(self._failures) > 10_000:  # bound memory under a spray of addresses
                for k in [k for k, q in self._failures.items() if not q]:
                    del self._failures[k]


def client_limiter(request: Request) -> ClientLimiter:
    """The app's limiter (made on first use: create_app is not ours to edit)."""
    state = request.app.state
    limiter: ClientLimiter | None = getattr(state, "admin_client_limiter", None)
    if limiter is None:
        limiter = ClientLimiter()
        state.admin_client_limiter = limiter
    return limiter


def client_key(request: Request) -> str:
    return request.client.host if request.client else "unknown"


# ------------------------------------------------------------------------------- sessions


def token_sha256(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def csrf_for(session_token: str) -> str:
    return hmac.new(session_token.encode(), b"lfd-admin-csrf", hashlib.sha256).hexdigest()


@dataclass(frozen=True)
class LoginResult:
    token: str
    identity: AdminIdentity


def login(
    session: Session, username: str, password: str, *, limiter: ClientLimiter, client: str
) -> LoginResult | None:
    """Check the password under both rate limits; on success open a session.

    A failure returns None after writing its attempt row: the caller commits that row and
    only then answers 401 (raising here would roll the record of the failure back).
    """
    username = username.strip()
    if limiter.blocked(client):
        raise TooManyAttempts("too many failed logins from this client; try again later")
    since = utcnow() - LOGIN_WINDOW
    if repo.recent_failures(session, username[:64], since) >= MAX_FAILURES_PER_USERNAME:
        raise TooManyAttempts("too many failed logins for this user; try again in 15 minutes")
    account = repo.account_by_username(session, username)
    ok = False
    if account is None or account.disabled:
        _spend_dummy_verification(password)
    else:
        ok = _verify(account.password_hash, password)
    repo.record_attempt(session, username[:64], success=ok)
    if not ok or account is None:
        limiter.fail(client)
        return None
    if _hasher.check_needs_rehash(account.password_hash):
        account.password_hash = hash_password(password)
    token = secrets.token_urlsafe(32)
    now = utcnow()
    row = AdminSession(
        account_id=account.id,
        token_sha256=token_sha256(token),
        created_at=now,
        last_seen_at=now,
        expires_at=now + SESSION_LIFETIME,
    )
    session.add(row)
    session.flush()
    audit(session, f"admin:{account.username}", "admin.login", session_id=row.id)
    return LoginResult(
        token, AdminIdentity(account.id, account.username, row.id, csrf_for(token), row.expires_at)
    )


def logout(session: Session, identity: AdminIdentity) -> None:
    row = session.get(AdminSession, identity.session_id)
    if row is not None and row.revoked_at is None:
        row.revoked_at = utcnow()
    audit(session, identity.actor, "admin.logout", session_id=identity.session_id)


def set_session_cookie(response: Response, token: str, settings: ApiSettings) -> None:
    response.set_cookie(
        SESSION_COOKIE,
        token,
        httponly=True,
        samesite="strict",
        secure=settings.cookie_secure,
        path=COOKIE_PATH,
        max_age=int(SESSION_LIFETIME.total_seconds()),
    )


def clear_session_cookie(response: Response, settings: ApiSettings) -> None:
    response.delete_cookie(
        SESSION_COOKIE,
        path=COOKIE_PATH,
        httponly=True,
        samesite="strict",
        secure=settings.cookie_secure,
    )


def _origin_matches(request: Request) -> bool:
    origin = request.headers.get("origin")
    if origin is None:
        return True  # same-origin fetches may omit it; the CSRF token still decides
    host = request.headers.get("host", "")
    return urlsplit(origin).netloc.lower() == host.lower()


def check_origin(request: Request) -> None:
    if request.method not in SAFE_METHODS and not _origin_matches(request):
        raise Forbidden("cross-origin request refused")


def require_admin(
    request: Request, session: AdminSessionDep, settings: SettingsDep
) -> AdminIdentity:
    """The router-level guard of every dashboard route (deny by default)."""
    token = request.cookies.get(SESSION_COOKIE)
    if not token:
        if request.cookies.get(settings.cookie_name):
            raise Forbidden("a participant link does not give access to the dashboard")
        raise NotAuthenticated("log in to the dashboard")
    if len(token) > 200:
        raise NotAuthenticated("log in to the dashboard")
    row = repo.session_by_token_hash(session, token_sha256(token))
    now = utcnow()
    if (
        row is None
        or row.revoked_at is not None
        or row.expires_at <= now
        or now - row.last_seen_at > IDLE_TIMEOUT
    ):
        raise NotAuthenticated("your dashboard session has ended; log in again")
    account = session.get(ExperimenterAccount, row.account_id)
    if account is None or account.disabled:
        raise NotAuthenticated("your dashboard session has ended; log in again")
    csrf = csrf_for(token)
    if request.method not in SAFE_METHODS:
        check_origin(request)
        sent = request.headers.get(CSRF_HEADER, "")
        if not hmac.compare_digest(sent.encode(), csrf.encode()):
            raise Forbidden("missing or wrong CSRF token")
    if now - row.last_seen_at > TOUCH_EVERY:
        row.last_seen_at = now
    return AdminIdentity(account.id, account.username, row.id, csrf, row.expires_at)


CurrentAdmin = Annotated[AdminIdentity, Depends(require_admin)]
