"""Teleoperated trajectories: idempotent, validated steps; crash recovery restarts the slot;
an unsuccessful demo may be redone when the protocol allows."""

from __future__ import annotations

import math

import pytest
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import STATE, make_study, step_in, store_counts, synthetic, walk_to

from lfd_study.db import unit_of_work
from lfd_study.db.models import (
    Trajectory,
    TrajectoryStatus,
)
from lfd_study.study import repository as repo
from lfd_study.study.errors import (
    Conflict,
    InvalidInput,
    NotFound,
)
from lfd_study.study.kernel.steps import StepIn, record_steps
from lfd_study.study.tasks import (
    TeleopTask,
    get_current_task,
)
from lfd_study.study.teleop import (
    decide_trajectory,
    finish_trajectory,
    recover_interrupted,
    start_trajectory,
)


def test_teleop_steps_are_idempotent_and_validated(factory: sessionmaker[Session]) -> None:
    _, (e, _) = make_study(factory)
    task = walk_to(factory, synthetic(e), "practice_hc")
    assert task.kind == "teleop"
    with unit_of_work(factory) as s:
        info = start_trajectory(s, e.participant_id, task.phase_index)
    tid = info.trajectory_id
    assert info.next_t == 0
    assert info.initial_state.startswith("{")
    with unit_of_work(factory) as s:
        ack = record_steps(s, tid, [step_in(0), step_in(1), step_in(2)])
    assert (ack.highest_t, ack.inserted, ack.duplicates) == (2, 3, 0)
    with unit_of_work(factory) as s:
        before = store_counts(s)

    # The same batch resent (a lost acknowledgement): duplicates, nothing new.
    with unit_of_work(factory) as s:
        ack = record_steps(s, tid, [step_in(1), step_in(2)])
    assert (ack.highest_t, ack.inserted, ack.duplicates) == (2, 0, 2)
    # Overlapping resend plus new steps.
    with unit_of_work(factory) as s:
        ack = record_steps(s, tid, [step_in(2), step_in(3)])
    assert (ack.highest_t, ack.inserted, ack.duplicates) == (3, 1, 1)
    with unit_of_work(factory) as s:
        before = store_counts(s)

    bad: list[tuple[list[StepIn], type[Exception], str]] = [
        ([step_in(2, rot=0.5)], Conflict, "different payload"),
        ([step_in(6)], Conflict, "gap"),
        ([step_in(4, rot=math.nan)], InvalidInput, "finite"),
        ([step_in(4, rot=math.inf)], InvalidInput, "finite"),
        ([step_in(4, ext=1.5)], InvalidInput, "outside the normalised control bounds"),
        ([step_in(4), step_in(6)], InvalidInput, "consecutive"),
        ([StepIn(t=-1, state=STATE, control=(0, 0))], InvalidInput, "outside"),
        ([StepIn(t=4, state="{not json", control=(0, 0))], InvalidInput, "JSON"),
        ([StepIn(t=4, state="[1, 2]", control=(0, 0))], InvalidInput, "object"),
        ([StepIn(t=4, state=STATE, control=(0, True))], InvalidInput, "number"),  # type: ignore[arg-type]
        ([StepIn(t=4, state=STATE, control=(0.0,))], InvalidInput, "pair"),  # type: ignore[arg-type]
        ([StepIn(t=4, state=STATE, control=(0, 0), driver="robot")], InvalidInput, "human"),
        ([StepIn(t=4, state=STATE, control=(0, 0), driver="cat")], InvalidInput, "driver"),
        ([step_in(4), step_in(5, rot=2.0)], InvalidInput, "bounds"),  # all-or-nothing batch
    ]
    for steps, error, message in bad:
        with pytest.raises(error, match=message), unit_of_work(factory) as s:
            record_steps(s, tid, steps)
        with unit_of_work(factory) as s:
            assert store_counts(s) == before, message
    with pytest.raises(NotFound), unit_of_work(factory) as s:
        record_steps(s, 424242, [step_in(0)])

    # A reload resumes the same trajectory where the server says it stands.
    with unit_of_work(factory) as s:
        again = start_trajectory(s, e.participant_id, task.phase_index)
        current = get_current_task(s, e.participant_id)
    assert again.trajectory_id == tid
    assert again.next_t == 4
    assert isinstance(current, TeleopTask)
    assert current.trajectory is not None
    assert current.trajectory.trajectory_id == tid
    assert current.resume_t == 4

    with unit_of_work(factory) as s:
        result = finish_trajectory(s, tid, success=True)
    assert result.kept
    assert not result.awaiting_decision
    with unit_of_work(factory) as s:
        assert finish_trajectory(s, tid, success=True).duplicate
        with pytest.raises(Conflict):
            finish_trajectory(s, tid, success=False)
    with unit_of_work(factory) as s:
        assert record_steps(s, tid, [step_in(3)]).duplicates == 1  # resend after finish
    with pytest.raises(Conflict, match="complete"), unit_of_work(factory) as s:
        record_steps(s, tid, [step_in(4)])
    with unit_of_work(factory) as s:
        assert get_current_task(s, e.participant_id).phase_kind == "practice_rc"


def test_recover_interrupted_marks_incomplete_and_restarts_the_slot(
    factory: sessionmaker[Session],
) -> None:
    _, (e, _) = make_study(factory)
    task = walk_to(factory, synthetic(e), "practice_hc")
    with unit_of_work(factory) as s:
        info = start_trajectory(s, e.participant_id, task.phase_index)
        record_steps(s, info.trajectory_id, [step_in(0), step_in(1)])
    with unit_of_work(factory) as s:
        assert recover_interrupted(s) == 1
    with unit_of_work(factory) as s:
        traj = s.get(Trajectory, info.trajectory_id)
        assert traj is not None
        assert traj.status == TrajectoryStatus.INCOMPLETE
        assert traj.discard_reason == "interrupted"
        assert not traj.kept
        assert repo.step_count(s, info.trajectory_id) == 2  # acknowledged steps stay
        resumed = start_trajectory(s, e.participant_id, task.phase_index)
    assert resumed.trajectory_id != info.trajectory_id
    assert (resumed.slot, resumed.attempt, resumed.next_t) == (0, 1, 0)
    assert resumed.initial_state == info.initial_state  # the same demo, started afresh


def test_unsuccessful_demo_may_be_redone_when_the_protocol_allows(
    factory: sessionmaker[Session],
) -> None:
    _, (e, _) = make_study(factory)
    task = walk_to(factory, synthetic(e), "hc_demos")  # initial_hc (pilot allows 2 attempts)
    index = task.phase_index
    assert index is not None
    with unit_of_work(factory) as s:
        first = start_trajectory(s, e.participant_id, index)
        record_steps(s, first.trajectory_id, [step_in(0)])
        result = finish_trajectory(s, first.trajectory_id, success=False)
    assert result.awaiting_decision
    assert not result.kept
    with unit_of_work(factory) as s:
        assert get_current_task(s, e.participant_id).kind == "review"
        with pytest.raises(Conflict, match="redo"):
            start_trajectory(s, e.participant_id, index)
    with unit_of_work(factory) as s:
        decide_trajectory(s, first.trajectory_id, redo=True)
    with unit_of_work(factory) as s:
        second = start_trajectory(s, e.participant_id, index)
        record_steps(s, second.trajectory_id, [step_in(0)])
        result = finish_trajectory(s, second.trajectory_id, success=False)
    assert (second.slot, second.attempt) == (0, 1)
    assert result.kept
    assert not result.awaiting_decision
    with unit_of_work(factory) as s:
        kept = {
            t.id: (t.kept, t.discard_reason)
            for t in repo.phase_trajectories(s, e.participant_id, index)
        }
    assert kept == {first.trajectory_id: (False, "redone"), second.trajectory_id: (True, None)}


def test_the_device_check_is_asked_for_until_a_first_teleoperation_is_complete(
    factory: sessionmaker[Session],
) -> None:
    """`needs_device_check` (the page's environment check before the first demonstration)
    holds until one human-driven trajectory is complete; one still recording does not
    count. (One EXISTS now, where every task read used to load all the trajectories.)"""
    _, (e, _) = make_study(factory)
    participant = synthetic(e)
    task = walk_to(factory, participant, "practice_hc")
    assert isinstance(task, TeleopTask)
    assert task.needs_device_check
    with unit_of_work(factory) as s:
        info = start_trajectory(s, e.participant_id, task.phase_index)
        record_steps(s, info.trajectory_id, [step_in(0)])
    with unit_of_work(factory) as s:
        recording = get_current_task(s, e.participant_id)
    assert isinstance(recording, TeleopTask)
    assert recording.needs_device_check
    with unit_of_work(factory) as s:
        finish_trajectory(s, info.trajectory_id, success=True)
    after = walk_to(factory, participant, "hc_demos")  # the next teleoperation phase
    assert isinstance(after, TeleopTask)
    assert not after.needs_device_check
