"""Browser sessions: one active session per participant, enforced by a unique column.

A second tab is refused unless the participant chose "continue here", which ends the old
session in the same transaction.
"""

from __future__ import annotations

import json
import secrets
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from lfd_study.db.models import (
    ParticipantSession,
    utcnow,
)
from lfd_study.study import repository as repo
from lfd_study.study.errors import (
    NotFound,
    SessionConflict,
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
