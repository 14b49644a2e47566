"""Teleoperated trajectories (practice_hc, hc_demos, consistency_teleop).

The participant drives; the server's simulation records each step
(:mod:`lfd_study.study.kernel.steps`). A reload resumes the open trajectory at ``next_t``;
a trajectory cut off by a crash is marked incomplete at start-up and its slot restarts.
After an unsuccessful HC demo the participant may redo it, if the protocol allows.
"""

from __future__ import annotations

import datetime as dt

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from lfd_study.db.models import (
    TeleopPause,
    Trajectory,
    TrajectoryStatus,
    utcnow,
)
from lfd_study.study import repository as repo
from lfd_study.study.errors import (
    Conflict,
    InvalidInput,
    NotFound,
    WrongPhase,
)
from lfd_study.study.kernel.audit import (
    SYSTEM,
    audit,
)
from lfd_study.study.kernel.context import (
    HUMAN_DRIVEN,
    TELEOP_PHASES,
    TRAJECTORY_KIND,
    context_of,
    get_participant,
    require_phase,
    touch,
)
from lfd_study.study.kernel.slots import (
    filled_slots,
    next_slot,
    slot_count,
)
from lfd_study.study.kernel.streams import initial_state
from lfd_study.study.kernel.trajectories import (
    FinishResult,
    TrajectoryInfo,
    finish_result,
    mark_incomplete,
    pending_review,
    trajectory_info,
    trajectory_to_finish,
)
from lfd_study.study.progress import (
    accept,
)
from lfd_study.study.protocol import (
    HcDemosPhase,
)


def start_trajectory(
    session: Session, participant_id: int, phase_index: int, *, session_id: int | None = None
) -> TrajectoryInfo:
    """Start (or resume) the participant's teleoperated trajectory in this phase."""
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    planned = require_phase(ctx, phase_index, TELEOP_PHASES)
    trajectories = repo.phase_trajectories(session, participant_id, phase_index)
    for traj in trajectories:
        if traj.status == TrajectoryStatus.RECORDING:
            return trajectory_info(session, traj)
    if pending_review(trajectories) is not None:
        raise Conflict("decide whether to redo the last demonstration first")
    filled = filled_slots(trajectories)
    slot = next_slot(filled)
    if slot >= slot_count(
        planned.phase, session, ctx, planned
    ):  # pragma: no cover - advanced already
        raise WrongPhase("all trajectories of this phase are done")
    attempt = sum(1 for t in trajectories if t.slot == slot)
    state, seed = initial_state(ctx, phase_index, slot)
    traj = Trajectory(
        participant_id=participant_id,
        phase_index=phase_index,
        phase_id=planned.phase.id,
        kind=TRAJECTORY_KIND[planned.phase.kind],
        conditions=list(planned.conditions),
        slot=slot,
        attempt=attempt,
        initial_state=state,
        initial_state_seed=seed,
        session_id=session_id,
    )
    session.add(traj)
    try:
        session.flush()
    except IntegrityError as exc:
        raise Conflict("another request started this trajectory at the same time; retry") from exc
    touch(participant)
    return trajectory_info(session, traj, new=True)


def preview_state(session: Session, participant_id: int, phase_index: int) -> str:
    """The pile the participant's next demonstration in this phase starts from (JSON), so
    the page can show it before Begin; the open attempt's own pile when one is recording.
    Nothing is written: `start_trajectory` draws the same pile (streams are deterministic)."""
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    require_phase(ctx, phase_index, TELEOP_PHASES)
    trajectories = repo.phase_trajectories(session, participant_id, phase_index)
    for traj in trajectories:
        if traj.status == TrajectoryStatus.RECORDING:
            return traj.initial_state
    state, _ = initial_state(ctx, phase_index, next_slot(filled_slots(trajectories)))
    return state


def finish_trajectory(session: Session, trajectory_id: int, *, success: bool) -> FinishResult:
    """Close a teleoperated trajectory; it fills its slot unless a redo is on offer."""
    traj = trajectory_to_finish(
        session,
        trajectory_id,
        success,
        kinds=HUMAN_DRIVEN,
        not_this_kind="a {kind} trajectory is not finished by the participant",
    )
    if isinstance(traj, FinishResult):
        return traj
    participant = get_participant(session, traj.participant_id)
    ctx = context_of(session, participant)
    planned = require_phase(ctx, traj.phase_index, TELEOP_PHASES)
    if repo.step_count(session, trajectory_id) == 0:
        raise InvalidInput("a trajectory needs at least one step")
    traj.status = TrajectoryStatus.COMPLETE
    traj.success = success
    traj.finished_at = utcnow()
    settings = ctx.protocol.settings
    with session.no_autoflush:  # `traj` (loaded, so read as changed) goes out in one UPDATE
        trajectories = repo.phase_trajectories(session, participant.id, traj.phase_index)
    finished_attempts = sum(
        1 for t in trajectories if t.slot == traj.slot and t.status == TrajectoryStatus.COMPLETE
    )
    redo_possible = (
        not success
        and isinstance(planned.phase, HcDemosPhase)
        and settings.allow_hc_redo
        and finished_attempts < settings.max_hc_attempts
    )
    if not redo_possible:
        accept(session, ctx, planned, traj, trajectories)
    session.flush()
    touch(participant)
    return finish_result(traj, duplicate=False)


def decide_trajectory(session: Session, trajectory_id: int, *, redo: bool) -> FinishResult:
    """After an unsuccessful demo: redo it (discarded, kept in the store) or keep it."""
    traj = repo.get_trajectory(session, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    if traj.accepted or traj.discard_reason == "redone":
        if traj.accepted == (not redo):
            return finish_result(traj, duplicate=True)
        raise Conflict(f"trajectory {trajectory_id} was already decided")
    if traj.status != TrajectoryStatus.COMPLETE:
        raise Conflict(f"trajectory {trajectory_id} is {traj.status.value}")
    participant = get_participant(session, traj.participant_id)
    ctx = context_of(session, participant)
    planned = require_phase(ctx, traj.phase_index, TELEOP_PHASES)
    if redo:
        traj.kept = False
        traj.discard_reason = "redone"
    else:
        accept(session, ctx, planned, traj)
    session.flush()
    return finish_result(traj, duplicate=False)


def record_pause(
    session: Session,
    trajectory_id: int,
    t: int,
    *,
    paused_at: dt.datetime,
    resumed_at: dt.datetime,
) -> TeleopPause:
    """A resumed demonstration went on at step `t`: store how long it stood still.

    The page waits for "Continue" after a reload, a reconnect, a take-over or the
    experimenter's pause, so this is the time the participant was away from the controls
    (`paused_at`: the last step before it; `resumed_at`: step `t`'s command).
    """
    traj = repo.get_trajectory(session, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    if traj.status != TrajectoryStatus.RECORDING:
        raise Conflict(f"trajectory {trajectory_id} is {traj.status.value}")
    seconds = max(0.0, (resumed_at - paused_at).total_seconds())
    pause = TeleopPause(
        trajectory_id=trajectory_id,
        t=t,
        paused_at=paused_at,
        resumed_at=resumed_at,
        seconds=seconds,
    )
    session.add(pause)
    session.flush()
    return pause


def recover_interrupted(session: Session) -> int:
    """At server start-up: every trajectory still recording was cut off by a crash.

    They are marked incomplete (their acknowledged steps stay), so each participant
    restarts that demonstration from its initial state, as a new attempt of the same slot.
    """
    count = 0
    for traj in repo.recording_trajectories(session):
        mark_incomplete(traj, "interrupted")
        count += 1
    if count:
        audit(session, SYSTEM, "recover.interrupted", trajectories=count)
    session.flush()
    return count
