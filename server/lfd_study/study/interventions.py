"""Intervention rollouts (hg_iterations, HG-DAgger): the robot drives, the participant
takes over where it goes wrong and hands back.

The server stays authoritative about who drives: each stored step says whether the robot's
policy θ_k or the participant chose its control, and a participant-driven step's control is
the participant's command (the label HG-DAgger trains on; the robot's steps carry none).
Steps go through the one ingestion path (:mod:`lfd_study.study.kernel.steps`), so the
rules of teleoperation hold here too: contiguous, idempotent, acknowledged once durable. A
reload resumes the open rollout at ``next_t``; a rollout cut off by a crash is marked
incomplete at start-up (as teleoperated ones are) and its slot restarts. Every finished
rollout fills its slot, singulated or not, as an RC rollout does: there is no redo.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from lfd_study.db.models import Policy, Trajectory, TrajectoryKind, TrajectoryStatus, utcnow
from lfd_study.study import repository as repo
from lfd_study.study.errors import Conflict, InvalidInput, NotFound, TrainingPending, WrongPhase
from lfd_study.study.kernel.context import (
    INTERVENTION_PHASES,
    TRAJECTORY_KIND,
    context_of,
    get_participant,
    require_phase,
    touch,
)
from lfd_study.study.kernel.slots import (
    filled_slots,
    iteration_policy_size,
    next_slot,
    slot_count,
)
from lfd_study.study.kernel.streams import initial_state
from lfd_study.study.kernel.trajectories import (
    FinishResult,
    TrajectoryInfo,
    finish_result,
    trajectory_info,
    trajectory_to_finish,
)
from lfd_study.study.progress import accept
from lfd_study.study.protocol import HgIterationsPhase


@dataclass(frozen=True)
class InterventionRun:
    """An open intervention rollout and the robot that drives it (θ_iteration's weights)."""

    trajectory: TrajectoryInfo
    iteration: int
    policy_id: int
    #: θ_iteration's weights by content hash (`training.weights`), a pre-0400 row's file.
    policy_sha256: str
    policy_legacy_path: str | None
    policy_preset: str
    #: Playback rate relative to the protocol's control rate (1.0: real time).
    speed: float


def _run(session: Session, traj: Trajectory, speed: float) -> InterventionRun:
    policy = session.get(Policy, traj.policy_id) if traj.policy_id is not None else None
    if policy is None or traj.iteration is None:  # pragma: no cover - set at creation
        raise NotFound(f"the policy of intervention rollout {traj.id} does not exist")
    return InterventionRun(
        trajectory_info(session, traj),
        traj.iteration,
        policy.id,
        policy.weights_sha256,
        policy.weights_path,
        policy.preset,
        speed,
    )


def start_intervention(
    session: Session, participant_id: int, phase_index: int, *, session_id: int | None = None
) -> InterventionRun:
    """Start (or resume) the participant's next intervention rollout in this phase.

    Raises :class:`TrainingPending` while θ_k for the slot's iteration is being trained.
    """
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    planned = require_phase(ctx, phase_index, INTERVENTION_PHASES)
    phase = planned.phase
    assert isinstance(phase, HgIterationsPhase)
    trajectories = repo.phase_trajectories(session, participant_id, phase_index)
    for traj in trajectories:
        if traj.status == TrajectoryStatus.RECORDING:
            return _run(session, traj, phase.speed)
    slot = next_slot(filled_slots(trajectories))
    if slot >= slot_count(phase, session, ctx, planned):  # pragma: no cover - advanced
        raise WrongPhase("all intervention rollouts of this phase are done")
    iteration = slot // phase.n
    n = iteration_policy_size(ctx, planned, iteration)
    policy = repo.policy_for(session, participant_id, "hg", n)
    if policy is None:
        raise TrainingPending(f"policy θ_{iteration} ({n} demos) is still being trained")
    state, seed = initial_state(ctx, phase_index, slot)
    traj = Trajectory(
        participant_id=participant_id,
        phase_index=phase_index,
        phase_id=phase.id,
        kind=TRAJECTORY_KIND[phase.kind],
        conditions=list(planned.conditions),
        iteration=iteration,
        slot=slot,
        attempt=sum(1 for t in trajectories if t.slot == slot),
        initial_state=state,
        initial_state_seed=seed,
        policy_id=policy.id,
        session_id=session_id,
    )
    session.add(traj)
    try:
        session.flush()
    except IntegrityError as exc:
        raise Conflict("another request started this rollout at the same time; retry") from exc
    touch(participant)
    return _run(session, traj, phase.speed)


def finish_intervention(session: Session, trajectory_id: int, *, success: bool) -> FinishResult:
    """Close an intervention rollout; it fills its slot (idempotent for the same outcome)."""
    traj = trajectory_to_finish(
        session,
        trajectory_id,
        success,
        kinds=(TrajectoryKind.HG_ROLLOUT,),
        not_this_kind="a {kind} trajectory is not an intervention rollout",
    )
    if isinstance(traj, FinishResult):
        return traj
    participant = get_participant(session, traj.participant_id)
    ctx = context_of(session, participant)
    planned = require_phase(ctx, traj.phase_index, INTERVENTION_PHASES)
    if repo.step_count(session, trajectory_id) == 0:
        raise InvalidInput("a rollout needs at least one step")
    traj.status = TrajectoryStatus.COMPLETE
    traj.success = success
    traj.finished_at = utcnow()
    accept(session, ctx, planned, traj)
    session.flush()
    touch(participant)
    return finish_result(traj, duplicate=False)
