"""The engine's promises: the server owns the place, writes are idempotent and validated,
invalid input leaves stored data untouched, history is kept."""

from __future__ import annotations

import math

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study, synthetic, walk_to

from lfd_study.db import unit_of_work
from lfd_study.db.models import (
    AuditEvent,
    Label,
    OrderAssignment,
    Participant,
    ParticipantStatus,
    QuestionnaireAnswer,
    Step,
    Trajectory,
    TrajectoryStatus,
)
from lfd_study.sim import STATE_SET_VERSION
from lfd_study.study import repository as repo
from lfd_study.study.consent import give_consent
from lfd_study.study.enrolment import override_order, participant_for_token, set_participant_status
from lfd_study.study.errors import (
    Conflict,
    InvalidInput,
    NotFound,
    SessionConflict,
    WrongPhase,
)
from lfd_study.study.kernel.steps import StepIn, record_steps
from lfd_study.study.labelling import finish_labelling, record_label
from lfd_study.study.progress import complete_phase
from lfd_study.study.questionnaires import answer_questionnaire
from lfd_study.study.sessions import close_session, open_session, touch_session
from lfd_study.study.tasks import (
    LabelTask,
    QuestionnaireTask,
    StoppedTask,
    TeleopTask,
    get_current_task,
)
from lfd_study.study.teleop import (
    decide_trajectory,
    finish_trajectory,
    recover_interrupted,
    start_trajectory,
)

STATE = {"step": 0, "robot": {"rotation": 0.0}, "objects": []}


def _counts(s: Session) -> tuple[int, int, int]:
    return (
        s.scalar(select(func.count()).select_from(Step)) or 0,
        s.scalar(select(func.count()).select_from(Label)) or 0,
        s.scalar(select(func.count()).select_from(Trajectory)) or 0,
    )


def _step(t: int, rot: float = 0.1, ext: float = -0.2, state: dict | None = None) -> StepIn:  # type: ignore[type-arg]
    return StepIn(t=t, state=state or {**STATE, "step": t}, control=(rot, ext))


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


def test_a_study_keeps_to_the_initial_state_set_it_began_with(
    factory: sessionmaker[Session],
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
        study.state_set_version = "singulation-states-v1"  # as if begun by an older build
    with unit_of_work(factory) as s:
        before = _counts(s)
    with pytest.raises(Conflict, match="singulation-states-v1"), unit_of_work(factory) as s:
        start_trajectory(s, e.participant_id, task.phase_index)
    with unit_of_work(factory) as s:
        assert _counts(s) == before  # nothing drawn, nothing stored
        assert get_current_task(s, e.participant_id).kind == "teleop"  # still readable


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
        ack = record_steps(s, tid, [_step(0), _step(1), _step(2)])
    assert (ack.highest_t, ack.inserted, ack.duplicates) == (2, 3, 0)
    with unit_of_work(factory) as s:
        before = _counts(s)

    # The same batch resent (a lost acknowledgement): duplicates, nothing new.
    with unit_of_work(factory) as s:
        ack = record_steps(s, tid, [_step(1), _step(2)])
    assert (ack.highest_t, ack.inserted, ack.duplicates) == (2, 0, 2)
    # Overlapping resend plus new steps.
    with unit_of_work(factory) as s:
        ack = record_steps(s, tid, [_step(2), _step(3)])
    assert (ack.highest_t, ack.inserted, ack.duplicates) == (3, 1, 1)
    with unit_of_work(factory) as s:
        before = _counts(s)

    bad: list[tuple[list[StepIn], type[Exception], str]] = [
        ([_step(2, rot=0.5)], Conflict, "different payload"),
        ([_step(6)], Conflict, "gap"),
        ([_step(4, rot=math.nan)], InvalidInput, "finite"),
        ([_step(4, rot=math.inf)], InvalidInput, "finite"),
        ([_step(4, ext=1.5)], InvalidInput, "outside the normalised control bounds"),
        ([_step(4), _step(6)], InvalidInput, "consecutive"),
        ([StepIn(t=-1, state=STATE, control=(0, 0))], InvalidInput, "outside"),
        ([StepIn(t=4, state="{not json", control=(0, 0))], InvalidInput, "JSON"),
        ([StepIn(t=4, state="[1, 2]", control=(0, 0))], InvalidInput, "object"),
        ([StepIn(t=4, state=STATE, control=(0, True))], InvalidInput, "number"),  # type: ignore[arg-type]
        ([StepIn(t=4, state=STATE, control=(0.0,))], InvalidInput, "pair"),  # type: ignore[arg-type]
        ([StepIn(t=4, state=STATE, control=(0, 0), driver="robot")], InvalidInput, "human"),
        ([StepIn(t=4, state=STATE, control=(0, 0), driver="cat")], InvalidInput, "driver"),
        ([_step(4), _step(5, rot=2.0)], InvalidInput, "bounds"),  # all-or-nothing batch
    ]
    for steps, error, message in bad:
        with pytest.raises(error, match=message), unit_of_work(factory) as s:
            record_steps(s, tid, steps)
        with unit_of_work(factory) as s:
            assert _counts(s) == before, message
    with pytest.raises(NotFound), unit_of_work(factory) as s:
        record_steps(s, 424242, [_step(0)])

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
        assert record_steps(s, tid, [_step(3)]).duplicates == 1  # resend after finish
    with pytest.raises(Conflict, match="complete"), unit_of_work(factory) as s:
        record_steps(s, tid, [_step(4)])
    with unit_of_work(factory) as s:
        assert get_current_task(s, e.participant_id).phase_kind == "practice_rc"


def test_recover_interrupted_marks_incomplete_and_restarts_the_slot(
    factory: sessionmaker[Session],
) -> None:
    _, (e, _) = make_study(factory)
    task = walk_to(factory, synthetic(e), "practice_hc")
    with unit_of_work(factory) as s:
        info = start_trajectory(s, e.participant_id, task.phase_index)
        record_steps(s, info.trajectory_id, [_step(0), _step(1)])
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
        record_steps(s, first.trajectory_id, [_step(0)])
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
        record_steps(s, second.trajectory_id, [_step(0)])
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


def test_labels_keep_history_and_refuse_bad_input(factory: sessionmaker[Session]) -> None:
    _, (e, _) = make_study(factory)
    p = synthetic(e)
    task = walk_to(factory, p, "practice_rc")
    assert isinstance(task, LabelTask)
    assert task.trajectory is None
    from tests.study.helpers import simulation

    sim = simulation(factory)
    info = sim._robot_rollout(p, task.phase_index)
    tid = info.trajectory_id
    with unit_of_work(factory) as s:
        n_steps = repo.step_count(s, tid)
        robot = repo.trajectory_steps(s, tid)
        assert all(st.driver.value == "robot" for st in robot)
    with unit_of_work(factory) as s:
        assert not record_label(s, tid, 0, 0.5, 0.5).duplicate
        assert record_label(s, tid, 0, 0.5, 0.5).duplicate
        assert not record_label(s, tid, 0, -0.5, 0.1, revision=2).duplicate  # an edit
    with unit_of_work(factory) as s:
        before = _counts(s)
    for call, error in [
        (lambda s: record_label(s, tid, 0, 0.9, 0.9), Conflict),  # rev 1 differs
        (lambda s: record_label(s, tid, 0, 0.9, 0.9, revision=4), Conflict),  # skip
        (lambda s: record_label(s, tid, n_steps + 5, 0.1, 0.1), NotFound),
        (lambda s: record_label(s, tid, 1, math.nan, 0.1), InvalidInput),
        (lambda s: record_label(s, tid, 1, 0.1, -1.01), InvalidInput),
        (lambda s: record_label(s, 999999, 1, 0.1, 0.1), NotFound),
    ]:
        with pytest.raises(error), unit_of_work(factory) as s:
            call(s)
        with unit_of_work(factory) as s:
            assert _counts(s) == before
    with pytest.raises(Conflict, match="label at least"), unit_of_work(factory) as s:
        finish_labelling(s, tid)  # the pilot needs half the frames labelled
    with unit_of_work(factory) as s:
        for t in range(1, n_steps):
            record_label(s, tid, t, 0.2, 0.3)
        result = finish_labelling(s, tid)
    assert result.kept
    with unit_of_work(factory) as s:
        versions = repo.label_versions(s, tid, 0)
        assert [(v.revision, v.rotation) for v in versions] == [(1, 0.5), (2, -0.5)]
        assert repo.latest_labels(s, tid)[0].revision == 2
    with pytest.raises(Conflict), unit_of_work(factory) as s:
        record_label(s, tid, 0, 0.1, 0.1, revision=3)  # closed once finished


def test_questionnaire_answers_are_validated_and_idempotent(
    factory: sessionmaker[Session],
) -> None:
    _, (e, _) = make_study(factory, protocol_file="laskey2017_consistency.yaml")
    # Walk through consent, instructions, practice and the consistency phases.
    p = synthetic(e)
    task = walk_to(factory, p, "questionnaire", protocol_file="laskey2017_consistency.yaml")
    index = task.phase_index
    assert isinstance(task, QuestionnaireTask)
    assert task.items[0].id == "relabel_difficulty"
    pid = e.participant_id
    for answers, message in [
        ({}, "needs an answer"),
        ({"relabel_difficulty": 8}, "outside"),
        ({"relabel_difficulty": 2.5}, "step"),
        ({"relabel_difficulty": "a lot"}, "number"),
        ({"relabel_difficulty": 3, "extra": 1}, "unknown"),
    ]:
        with pytest.raises(InvalidInput, match=message), unit_of_work(factory) as s:
            answer_questionnaire(s, pid, index, answers)
    with unit_of_work(factory) as s:
        assert not answer_questionnaire(s, pid, index, {"relabel_difficulty": 3}).duplicate
    with unit_of_work(factory) as s:
        assert answer_questionnaire(s, pid, index, {"relabel_difficulty": 3}).duplicate
        with pytest.raises(Conflict):
            answer_questionnaire(s, pid, index, {"relabel_difficulty": 4})
        assert s.scalar(select(func.count()).select_from(QuestionnaireAnswer)) == 1
        assert get_current_task(s, pid).kind == "done"
        participant = s.get(Participant, pid)
        assert participant is not None
        assert participant.status == ParticipantStatus.COMPLETED
        # the relabel trajectories copy the teleop demos step for step
        relabels = [
            t
            for t in repo.participant_trajectories(s, pid)
            if t.kind.value == "consistency_relabel"
        ]
        assert len(relabels) == 5
        for r in relabels:
            assert r.source_trajectory_id is not None
            src = repo.trajectory_steps(s, r.source_trajectory_id)
            dst = repo.trajectory_steps(s, r.id)
            assert [(a.t, a.state, a.control_rotation) for a in src] == [
                (b.t, b.state, b.control_rotation) for b in dst
            ]
            assert repo.labelled_step_count(s, r.id) == len(dst)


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


def test_withdrawal_keeps_data_and_stops_writes(factory: sessionmaker[Session]) -> None:
    _, (e, _) = make_study(factory)
    task = walk_to(factory, synthetic(e), "practice_hc")
    with unit_of_work(factory) as s:
        info = start_trajectory(s, e.participant_id, task.phase_index)
        record_steps(s, info.trajectory_id, [_step(0)])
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
        record_steps(s, info.trajectory_id, [_step(1)])
