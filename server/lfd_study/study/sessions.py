"""Browser sessions: one active session per participant, enforced by a unique column.

A second tab is refused unless the participant chose "continue here", which ends the old
session in the same transaction.

The teleoperation socket is such a session (`claim_live_session`): each accepted socket
takes the participant's one row over, whichever server process it reached, and every write
it makes afterwards goes through `require_live_session` first, in the write's own
transaction. The take-over and the fence touch the same row (locked on PostgreSQL, the one
writer on SQLite), so a superseded socket's write either committed before the take-over or
is refused: the connection that replaced it reads a store nothing can be added to behind
its back. Servers learn of a take-over elsewhere from `live_states`, polled.
"""

from __future__ import annotations

import json
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

from sqlalchemy import Select, bindparam, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from lfd_study.db.models import (
    FINAL_STATUSES,
    Participant,
    ParticipantSession,
    ParticipantStatus,
    utcnow,
)
from lfd_study.study import repository as repo
from lfd_study.study.errors import (
    Conflict,
    NotFound,
    SessionConflict,
    SessionEnded,
)
from lfd_study.study.kernel.audit import (
    TOKEN_BYTES,
    audit,
    canonical_json,
    sha256_hex,
)
from lfd_study.study.kernel.context import (
    actor_of,
    end_session,
    get_participant,
    require_active,
    touch,
)


@dataclass(frozen=True)
class OpenedSession:
    session_id: int
    session_key: str
    replaced_session_id: int | None


def open_session(
    session: Session,
    participant_id: int,
    client_info: Mapping[str, Any] | None = None,
    *,
    takeover: bool = False,
) -> OpenedSession:
    """Open the participant's one active session; a second one is refused unless `takeover`.

    With ``takeover=True`` (the participant chose "continue here" in the new tab) the old
    session is ended first, in the same transaction. The database's unique column refuses a
    concurrent second session even if two requests race past the check here.
    """
    participant = get_participant(session, participant_id)
    require_active(participant)
    return _open(session, participant, client_info, takeover=takeover)


def _open(
    session: Session,
    participant: Participant,
    client_info: Mapping[str, Any] | None,
    *,
    takeover: bool,
) -> OpenedSession:
    participant_id = participant.id
    replaced: int | None = None
    current = repo.active_session(session, participant_id)
    if current is not None:
        if not takeover:
            raise SessionConflict(
                f"participant {participant.code} already has an active session (another tab?)"
            )
        end_session(current, "taken_over")
        replaced = current.id
        session.flush()
    key = secrets.token_urlsafe(TOKEN_BYTES)
    ps = ParticipantSession(
        participant_id=participant_id,
        active_participant_id=participant_id,
        session_key_sha256=sha256_hex(key),
        client_info=json.loads(canonical_json(dict(client_info or {}))),
    )
    session.add(ps)
    try:
        session.flush()
    except IntegrityError as exc:
        raise SessionConflict(
            f"participant {participant.code} already has an active session"
        ) from exc
    touch(participant)
    audit(
        session,
        actor_of(participant),
        "session.open",
        study_id=participant.study_id,
        participant_id=participant_id,
        session_id=ps.id,
        replaced_session_id=replaced,
    )
    return OpenedSession(ps.id, key, replaced)


def touch_session(session: Session, session_id: int) -> None:
    ps = session.get(ParticipantSession, session_id)
    if ps is None:
        raise NotFound(f"session {session_id} does not exist")
    if ps.active_participant_id is None:
        raise SessionConflict(f"session {session_id} has ended ({ps.end_reason})")
    ps.last_seen_at = utcnow()


def close_session(session: Session, session_id: int, reason: str = "closed") -> None:
    ps = session.get(ParticipantSession, session_id)
    if ps is None:
        raise NotFound(f"session {session_id} does not exist")
    if ps.active_participant_id is not None:
        end_session(ps, reason)


def claim_live_session(
    session: Session, participant_id: int, client_info: Mapping[str, Any] | None = None
) -> OpenedSession:
    """A teleoperation socket was accepted: it becomes the participant's one session.

    The session it replaces (another tab's socket, a dropped one, one on another server)
    ends here, in this transaction; from its commit on that socket's writes are refused by
    `require_live_session`. A paused participant may connect (the socket tells the page it
    is paused and when it resumes); a withdrawn or finished one may not.
    """
    participant = get_participant(session, participant_id)
    if participant.status in FINAL_STATUSES:
        raise Conflict(f"participant {participant.code} is {participant.status.value}")
    return _open(session, participant, client_info, takeover=True)


def require_live_session(session: Session, session_id: int) -> None:
    """The fence before every write of a socket: its session is still the active one.

    The row is locked (``FOR UPDATE``; SQLite has one writer anyway) so that a take-over
    committing meanwhile waits for this transaction, or this one sees it ended. A pause
    does not refuse it: the socket stops executing when it hears of the pause (`LiveWatch`),
    and the steps it executed before are the participant's and are kept.
    """
    refusal = lock_live_sessions(session, [session_id])[session_id]
    if refusal is not None:
        raise refusal


@cache
def _lock_statement() -> Select[int, int | None, str | None, str, ParticipantStatus]:
    # Built once, with an expanding parameter: a group commit runs it every tick (issue 14).
    return (
        select(
            ParticipantSession.id,
            ParticipantSession.active_participant_id,
            ParticipantSession.end_reason,
            Participant.code,
            Participant.status,
        )
        .join(Participant, Participant.id == ParticipantSession.participant_id)
        .where(ParticipantSession.id.in_(bindparam("ids", expanding=True)))
        .order_by(ParticipantSession.id)
        .with_for_update(of=ParticipantSession)
    )


def lock_live_sessions(
    session: Session, session_ids: Sequence[int]
) -> dict[int, SessionEnded | None]:
    """`require_live_session` for many sockets at once (a group commit): per session None
    (live) or the refusal its socket gets. One query whatever the number; the rows are
    locked in id order, so two servers' groups never wait on each other in a cycle."""
    ids = sorted(set(session_ids))
    if not ids:
        return {}
    session.flush()  # what the ORM's autoflush would do before its own query
    rows = session.connection().execute(_lock_statement(), {"ids": ids})
    out: dict[int, SessionEnded | None] = dict.fromkeys(
        ids, SessionEnded("this connection's session has ended (unknown)")
    )
    for sid, active, end_reason, code, status in rows:
        if active is None:
            out[sid] = SessionEnded(f"this connection's session has ended ({end_reason})")
        elif status not in (ParticipantStatus.ACTIVE, ParticipantStatus.PAUSED):
            out[sid] = SessionEnded(f"participant {code} is {status.value}")
        else:
            out[sid] = None
    return out


@dataclass(frozen=True)
class LiveState:
    """What a server watching a participant's open page needs to know, read in one query."""

    status: str
    #: The participant's active session (the socket that may drive), None when none.
    active_session_id: int | None


def live_states(session: Session, participant_ids: Sequence[int]) -> dict[int, LiveState]:
    """Status and active session of each participant (one query for all of a server's pages)."""
    if not participant_ids:
        return {}
    rows = session.execute(
        select(Participant.id, Participant.status, ParticipantSession.id)
        .outerjoin(ParticipantSession, ParticipantSession.active_participant_id == Participant.id)
        .where(Participant.id.in_(list(participant_ids)))
    ).all()
    return {pid: LiveState(status.value, sid) for pid, status, sid in rows}
