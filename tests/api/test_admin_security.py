"""The dashboard's security promises, checked over every admin route the app has.

Routes are enumerated from the app itself (descending into included routers), so a route
added later is covered without editing this file: without a session it answers 401/403,
with a participant's cookie 403, and a state-changing request without the CSRF token 403.
"""

from __future__ import annotations

import re
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from argon2 import PasswordHasher
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.api.admin import auth
from lfd_study.api.app import create_app
from lfd_study.api.settings import ApiSettings
from lfd_study.db import make_engine, make_session_factory, unit_of_work
from lfd_study.db.admin_models import AdminSession
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.protocol import load_protocol

REPO_ROOT = Path(__file__).resolve().parents[2]
PILOT = REPO_ROOT / "study_protocols" / "pilot.yaml"
PASSWORD = "correct horse battery staple"
PUBLIC_ADMIN_ROUTES = {("POST", "/api/admin/login")}
SAFE = {"GET", "HEAD", "OPTIONS"}


@dataclass
class AdminEnv:
    app: FastAPI
    factory: sessionmaker[Session]
    study_id: int
    participant_token: str
    participant_id: int


@pytest.fixture(autouse=True)
def fast_hasher(monkeypatch: pytest.MonkeyPatch) -> None:
    """argon2 at its real cost takes ~0.4 s per hash here; the tests check logic, not cost."""
    monkeypatch.setattr(auth, "_hasher", PasswordHasher(time_cost=1, memory_cost=1024))
    monkeypatch.setattr(auth, "_dummy_hash", None)


@pytest.fixture
def admin_env(db_url: str, tmp_path: Path) -> Iterator[AdminEnv]:
    """The dashboard over a migrated store of each backend (PostgreSQL when configured)."""
    url = db_url
    db = make_engine(url)
    factory = make_session_factory(db)
    protocol, source = load_protocol(PILOT)
    with unit_of_work(factory) as s:
        auth.create_account(s, "alice", PASSWORD)
        study = create_study(s, protocol, source, name="security")
        enrolled = enrol(s, study.id, 1)
        study_id = study.id
    settings = ApiSettings(database_url=url, frontend_dist=tmp_path / "no-dist")
    yield AdminEnv(
        create_app(settings), factory, study_id, enrolled[0].token, enrolled[0].participant_id
    )
    db.dispose()


def login(client: TestClient, username: str = "alice", password: str = PASSWORD) -> str:
    r = client.post("/api/admin/login", json={"username": username, "password": password})
    assert r.status_code == 200, r.text
    token: str = r.json()["csrf_token"]
    return token


def admin_routes(app: FastAPI) -> list[tuple[str, str]]:
    """(method, path) of every route under /api/admin, from the app's own route table."""
    try:
        from fastapi.routing import iter_route_contexts
    except ImportError:  # FastAPI before included routers were kept nested
        contexts = list(app.routes)
    else:
        contexts = list(iter_route_contexts(app.routes))
    out = set()
    for route in contexts:
        path = getattr(route, "path", None)
        methods = getattr(route, "methods", None) or {"WEBSOCKET"}
        if isinstance(path, str) and path.startswith("/api/admin"):
            out |= {(m, path) for m in methods if m != "HEAD"}
    return sorted(out)


def concrete(path: str) -> str:
    """Fill path parameters with an id that exists (1) or a plausible name."""
    return re.sub(r"\{[^}]+\}", "1", path)


def call(client: TestClient, method: str, path: str, **kwargs: object) -> int:
    return client.request(method, concrete(path), **kwargs).status_code  # type: ignore[arg-type]


def test_the_route_table_is_found(admin_env: AdminEnv) -> None:
    routes = admin_routes(admin_env.app)
    assert ("POST", "/api/admin/login") in routes
    assert ("GET", "/api/admin/studies/{study_id}/progress") in routes
    assert len(routes) >= 20
    assert all(m != "WEBSOCKET" for m, _ in routes), "a WebSocket admin route needs its own test"


def test_every_admin_route_refuses_without_a_session(admin_env: AdminEnv) -> None:
    with TestClient(admin_env.app) as client:
        for method, path in admin_routes(admin_env.app):
            if (method, path) in PUBLIC_ADMIN_ROUTES:
                continue
            assert call(client, method, path, json={}) in (401, 403), (method, path)


def test_every_admin_route_refuses_a_participant_cookie(admin_env: AdminEnv) -> None:
    with TestClient(admin_env.app) as client:
        r = client.get(f"/p/{admin_env.participant_token}", follow_redirects=False)
        assert r.status_code == 303
        assert client.cookies.get("lfd_participant") == admin_env.participant_token
        for method, path in admin_routes(admin_env.app):
            if (method, path) in PUBLIC_ADMIN_ROUTES:
                continue
            assert call(client, method, path, json={}) == 403, (method, path)


def test_a_participant_token_is_no_admin_session(admin_env: AdminEnv) -> None:
    with TestClient(admin_env.app) as client:
        client.cookies.set("lfd_admin_session", admin_env.participant_token, path="/api/admin")
        for method, path in admin_routes(admin_env.app):
            if (method, path) in PUBLIC_ADMIN_ROUTES:
                continue
            assert call(client, method, path, json={}) == 401, (method, path)


def test_state_changing_routes_need_the_csrf_token(admin_env: AdminEnv) -> None:
    with TestClient(admin_env.app) as client:
        csrf = login(client)
        writes = [
            (m, p)
            for m, p in admin_routes(admin_env.app)
            if m not in SAFE and (m, p) not in PUBLIC_ADMIN_ROUTES
        ]
        assert ("POST", "/api/admin/studies") in writes
        for method, path in writes:
            assert call(client, method, path, json={}) == 403, (method, path)
            bad = {"X-CSRF-Token": "0" * len(csrf)}
            assert call(client, method, path, json={}, headers=bad) == 403, (method, path)
            wrong_origin = {"X-CSRF-Token": csrf, "Origin": "https://evil.example"}
            assert call(client, method, path, json={}, headers=wrong_origin) == 403, (
                method,
                path,
            )
        # With the token the same requests get past the guard (then validation may refuse).
        ok = client.post(
            "/api/admin/studies",
            json={"library_file": "pilot.yaml"},
            headers={"X-CSRF-Token": csrf},
        )
        assert ok.status_code == 200, ok.text


def test_login_sets_a_strict_httponly_cookie_and_stores_only_a_hash(admin_env: AdminEnv) -> None:
    with TestClient(admin_env.app) as client:
        r = client.post("/api/admin/login", json={"username": "alice", "password": PASSWORD})
        cookie = r.headers["set-cookie"]
        assert "HttpOnly" in cookie
        assert "SameSite=strict" in cookie
        assert "Path=/api/admin" in cookie
        token = client.cookies.get("lfd_admin_session")
        assert token
    with admin_env.factory() as s:
        rows = s.query(AdminSession).all()
        assert len(rows) == 1
        assert rows[0].token_sha256 == auth.token_sha256(token)
        assert token not in rows[0].token_sha256


def test_secure_cookie_behind_tls(admin_env: AdminEnv, tmp_path: Path) -> None:
    settings = admin_env.app.state.settings.model_copy(update={"cookie_secure": True})
    app = create_app(settings)
    with TestClient(app, base_url="https://testserver") as client:
        r = client.post("/api/admin/login", json={"username": "alice", "password": PASSWORD})
        assert "Secure" in r.headers["set-cookie"]


def test_wrong_password_and_unknown_user_look_alike(admin_env: AdminEnv) -> None:
    with TestClient(admin_env.app) as client:
        a = client.post("/api/admin/login", json={"username": "alice", "password": "nope nope"})
        b = client.post("/api/admin/login", json={"username": "mallory", "password": "nope"})
        assert a.status_code == b.status_code == 401
        assert a.json() == b.json()


def test_login_is_rate_limited_per_username(admin_env: AdminEnv) -> None:
    with TestClient(admin_env.app) as client:
        for _ in range(auth.MAX_FAILURES_PER_USERNAME):
            r = client.post("/api/admin/login", json={"username": "alice", "password": "x" * 12})
            assert r.status_code == 401
        # Locked now, even with the right password, and across a restart (rows in the DB).
        r = client.post("/api/admin/login", json={"username": "alice", "password": PASSWORD})
        assert r.status_code == 429
    fresh = create_app(admin_env.app.state.settings)
    with TestClient(fresh) as client:
        r = client.post("/api/admin/login", json={"username": "alice", "password": PASSWORD})
        assert r.status_code == 429


def test_login_is_rate_limited_per_client(admin_env: AdminEnv) -> None:
    admin_env.app.state.admin_client_limiter = auth.ClientLimiter(max_failures=3)
    with TestClient(admin_env.app) as client:
        for i in range(3):
            r = client.post("/api/admin/login", json={"username": f"u{i}", "password": "x"})
            assert r.status_code == 401
        r = client.post("/api/admin/login", json={"username": "alice", "password": PASSWORD})
        assert r.status_code == 429


def test_logout_ends_the_session(admin_env: AdminEnv) -> None:
    with TestClient(admin_env.app) as client:
        csrf = login(client)
        token = client.cookies.get("lfd_admin_session")
        assert client.get("/api/admin/session").json()["csrf_token"] == csrf
        r = client.post("/api/admin/logout", headers={"X-CSRF-Token": csrf})
        assert r.status_code == 200
        assert client.get("/api/admin/session").status_code == 401
        # The old cookie, replayed, is dead too.
        client.cookies.set("lfd_admin_session", token or "", path="/api/admin")
        assert client.get("/api/admin/studies").status_code == 401


def test_disabled_account_loses_access(admin_env: AdminEnv) -> None:
    from lfd_study.db.admin_models import ExperimenterAccount

    with TestClient(admin_env.app) as client:
        login(client)
        assert client.get("/api/admin/studies").status_code == 200
        with unit_of_work(admin_env.factory) as s:
            account = s.query(ExperimenterAccount).filter_by(username="alice").one()
            account.disabled = True
        assert client.get("/api/admin/studies").status_code == 401


def test_create_user_cli(sqlite_url: str) -> None:
    from typer.testing import CliRunner

    from lfd_study.cli.main import app as cli

    url = sqlite_url
    path = url.removeprefix("sqlite:///")
    runner = CliRunner()
    args = ["admin", "create-user", "bob", "--password-stdin", "--db", url]
    r = runner.invoke(cli, args, input="a long enough password\n")
    assert r.exit_code == 0, r.output
    assert runner.invoke(cli, args, input="a long enough password\n").exit_code == 2
    assert runner.invoke(cli, [*args[:2], "eve", *args[3:]], input="short\n").exit_code == 2
    with sqlite3.connect(path) as conn:
        (stored,) = conn.execute(
            "SELECT password_hash FROM experimenter_accounts WHERE username = 'bob'"
        ).fetchone()
    conn.close()
    assert stored.startswith("$argon2id$")
    assert "a long enough password" not in stored
