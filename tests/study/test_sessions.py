"""Browser sessions: one active session per participant, takeover on request."""

from __future__ import annotations

import pytest
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study

from lfd_study.db import unit_of_work
from lfd_study.study.errors import (
    SessionConflict,
)
from lfd_study.study.sessions import close_session, open_session, touch_session


def test_one_active_session_per_participant(factory: sessionmaker[Session]) -> None:
    _, (e, other) = make_study(factory)
    with unit_of_work(factory) as s:
        first = open_session(s, e.participant_id, {"tab": 1})
        open_session(s, other.participant_id, {"tab": 1})  # another participant: fine
    with pytest.raises(SessionConflict), unit_of_work(factory) as s:
        open_session(s, e.participant_id, {"tab": 2})
    with unit_of_work(factory) as s:
        second = open_session(s, e.participant_id, {"tab": 2}, takeover=True)
    assert second.replaced_session_id == first.session_id
    with pytest.raises(SessionConflict), unit_of_work(factory) as s:
        touch_session(s, first.session_id)
    with unit_of_work(factory) as s:
        close_session(s, second.session_id)
        open_session(s, e.participant_id, {"tab": 3})
