"""The phase machine: the server owns the participant's place; phases are done in order."""

from __future__ import annotations

import pytest
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study

from lfd_study.db import unit_of_work
from lfd_study.study.consent import give_consent
from lfd_study.study.errors import (
    InvalidInput,
    NotFound,
    WrongPhase,
)
from lfd_study.study.progress import complete_phase
from lfd_study.study.tasks import (
    get_current_task,
)
from lfd_study.study.teleop import (
    start_trajectory,
)


def test_phases_must_be_done_in_order(factory: sessionmaker[Session]) -> None:
    _, (e, _) = make_study(factory)
    pid = e.participant_id
    with unit_of_work(factory) as s:
        task = get_current_task(s, pid)
        assert task.kind == "consent"
        assert task.phase_index == 0
    with pytest.raises(WrongPhase), unit_of_work(factory) as s:
        start_trajectory(s, pid, 3)  # practice_hc, but the participant is at consent
    with pytest.raises(WrongPhase), unit_of_work(factory) as s:
        complete_phase(s, pid, 0)  # consent is not acknowledged, it is given
    with pytest.raises(InvalidInput), unit_of_work(factory) as s:
        give_consent(s, pid, 0, "another version")
    with unit_of_work(factory) as s:
        assert not give_consent(s, pid, 0, "pilot-1").duplicate
    with unit_of_work(factory) as s:
        assert give_consent(s, pid, 0, "pilot-1").duplicate  # a resend
        assert get_current_task(s, pid).kind == "instructions"
    with pytest.raises(NotFound), unit_of_work(factory) as s:
        get_current_task(s, 9999)
