"""Enrolment: only token hashes stored, balanced orders, audited overrides, the state set a
study began with, and withdrawal that keeps data but stops writes."""

from __future__ import annotations

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study, step_in, store_counts, synthetic, walk_to

from lfd_study.db import unit_of_work
from lfd_study.db.models import (
    AuditEvent,
    OrderAssignment,
    Participant,
    ParticipantStatus,
    Trajectory,
)
from lfd_study.sim import STATE_SET_VERSION
from lfd_study.study import repository as repo
from lfd_study.study.enrolment import override_order, participant_for_token, set_participant_status
from lfd_study.study.errors import (
    Conflict,
    InvalidInput,
    NotFound,
)
from lfd_study.study.kernel.steps import record_steps
from lfd_study.study.tasks import (
    StoppedTask,
    get_current_task,
)
from lfd_study.study.teleop import (
    start_trajectory,
)


def test_enrol_stores_only_token_hashes_and_balances_orders(
    factory: sessionmaker[Session],
) -> None:
    _, enrolments = make_study(factory, n=4)
    assert [e.code for e in enrolments] == ["P001", "P002", "P003", "P004"]
    assert [e.block_order[0] for e in enrolments] == ["hc_block", "rc_block"] * 2
    for e in enrolments:
        assert len(e.token) >= 43  # 32 random bytes, url-safe base64: 256 bits
    with unit_of_work(factory) as s:
        hashes = {p.token_sha256 for p in s.scalars(select(Participant))}
        assert not {e.token for e in enrolments} & hashes
        assert participant_for_token(s, enrolments[2].token).code == "P003"
        with pytest.raises(NotFound):
            participant_for_token(s, "not-a-token")
        # the order is stored, and reading the task (a refresh) never changes it
        before = [o.block_order for o in s.scalars(select(OrderAssignment))]
    for _ in range(3):
        with unit_of_work(factory) as s:
            get_current_task(s, enrolments[0].participant_id)
    with unit_of_work(factory) as s:
        assert [o.block_order for o in s.scalars(select(OrderAssignment))] == before


def test_order_override_is_audited_and_refused_once_blocks_started(
    factory: sessionmaker[Session],
) -> None:
    _, (e, _) = make_study(factory)
    with unit_of_work(factory) as s:
        override_order(
            s, e.participant_id, ["rc_block", "hc_block"], reason="pilot swap", actor="admin:a"
        )
    with unit_of_work(factory) as s:
        assert repo.current_order(s, e.participant_id).block_order == ["rc_block", "hc_block"]  # type: ignore[union-attr]
        assert len(s.scalars(select(OrderAssignment)).all()) == 3  # history kept
        event = s.scalars(
            select(AuditEvent).where(AuditEvent.action == "participant.order_override")
        ).one()
        assert event.actor == "admin:a"
        assert event.details["previous"] == ["hc_block", "rc_block"]
    with pytest.raises(InvalidInput), unit_of_work(factory) as s:
        override_order(s, e.participant_id, ["hc_block"], reason="x", actor="admin:a")
    p = synthetic(e)
    walk_to(factory, p, "rc_iterations")
    with pytest.raises(Conflict, match="already started"), unit_of_work(factory) as s:
        override_order(
            s, e.participant_id, ["hc_block", "rc_block"], reason="late", actor="admin:a"
        )


@pytest.mark.parametrize("other", ["singulation-states-v1", "singulation-states-v3"])
def test_a_study_keeps_to_the_initial_state_set_it_began_with(
    factory: sessionmaker[Session], other: str
) -> None:
    study_id, (e, _) = make_study(factory)
    with unit_of_work(factory) as s:
        study = repo.get_study(s, study_id)
        assert study is not None
        assert study.state_set_version == STATE_SET_VERSION
    task = walk_to(factory, synthetic(e), "practice_hc")
    with unit_of_work(factory) as s:
        study = repo.get_study(s, study_id)
        assert study is not None
        study.state_set_version = other  # as if begun by another build
    with unit_of_work(factory) as s:
        before = store_counts(s)
    with pytest.raises(Conflict, match=other), unit_of_work(factory) as s:
        start_trajectory(s, e.participant_id, task.phase_index)
    with unit_of_work(factory) as s:
        assert store_counts(s) == before  # nothing drawn, nothing stored
        assert get_current_task(s, e.participant_id).kind == "teleop"  # still readable


def test_withdrawal_keeps_data_and_stops_writes(factory: sessionmaker[Session]) -> None:
    _, (e, _) = make_study(factory)
    task = walk_to(factory, synthetic(e), "practice_hc")
    with unit_of_work(factory) as s:
        info = start_trajectory(s, e.participant_id, task.phase_index)
        record_steps(s, info.trajectory_id, [step_in(0)])
    with unit_of_work(factory) as s:
        set_participant_status(
            s, e.participant_id, ParticipantStatus.WITHDRAWN, reason="asked", actor="admin:a"
        )
    with unit_of_work(factory) as s:
        assert get_current_task(s, e.participant_id) == StoppedTask(
            participant_id=e.participant_id,
            phase_index=-1,
            phase_id="",
            phase_kind="",
            block_id=None,
            title=None,
            reason="withdrawn",
        )
        assert repo.step_count(s, info.trajectory_id) == 1
        traj = s.get(Trajectory, info.trajectory_id)
        assert traj is not None
        assert traj.discard_reason == "withdrawn"
    with pytest.raises(Conflict), unit_of_work(factory) as s:
        record_steps(s, info.trajectory_id, [step_in(1)])
