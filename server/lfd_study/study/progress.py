"""The phase machine: a participant leaves a phase when its slots are filled (or it is
acknowledged), and entering a phase may ask for the policies it needs.

Training follows the protocol's checkpoints: a kept demonstration that brings a
condition's count to a checkpoint asks for that policy; an rc_iterations or hg_iterations
phase asks for its θ_0 on entry; train_evaluate asks for the final policies and is left
when every one of them is evaluated on the whole held-out set (possibly later, by the
worker: :func:`on_evaluations_recorded`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy.orm import Session

from lfd_study.db.models import (
    ParticipantStatus,
    PhaseProgress,
    Trajectory,
    utcnow,
)
from lfd_study.study import repository as repo
from lfd_study.study.errors import (
    Conflict,
)
from lfd_study.study.kernel.audit import (
    SYSTEM,
    audit,
)
from lfd_study.study.kernel.context import (
    ParticipantContext,
    context_of,
    get_participant,
    require_phase,
    touch,
)
from lfd_study.study.kernel.slots import (
    demo_counts,
    filled_slots,
    iteration_policy_size,
    slot_count,
)
from lfd_study.study.protocol import (
    ITERATION_CONDITION,
    InstructionsPhase,
    IterationPhase,
    PlannedPhase,
    TrainEvaluatePhase,
    WatchRobotPhase,
)
from lfd_study.study.training.jobs import evaluation_complete
from lfd_study.study.training.requests import request_training


@dataclass(frozen=True)
class WriteAck:
    """A participant's write was stored (or was a resend of a stored one)."""

    duplicate: bool


def advance(session: Session, ctx: ParticipantContext) -> None:
    """Complete the current phase and enter the next one (or finish the protocol)."""
    participant = ctx.participant
    now = utcnow()
    progress = repo.phase_progress(session, participant.id, participant.phase_index)
    if progress is not None and progress.completed_at is None:
        progress.completed_at = now
    participant.phase_index += 1
    nxt = ctx.current
    if nxt is None:
        participant.status = ParticipantStatus.COMPLETED
        participant.completed_at = now
        audit(
            session,
            SYSTEM,
            "participant.complete",
            study_id=participant.study_id,
            participant_id=participant.id,
        )
    else:
        session.add(
            PhaseProgress(
                participant_id=participant.id,
                phase_index=nxt.index,
                phase_id=nxt.phase.id,
                kind=nxt.phase.kind,
                block_id=nxt.block_id,
                started_at=now,
            )
        )
        on_enter(session, ctx, nxt)
    session.flush()


def on_enter(session: Session, ctx: ParticipantContext, planned: PlannedPhase) -> None:
    if isinstance(planned.phase, TrainEvaluatePhase):
        ensure_final_trainings(session, ctx, planned.phase)
        if final_evaluations_done(session, ctx, planned.phase):
            advance(session, ctx)
    elif isinstance(planned.phase, IterationPhase):
        condition = ITERATION_CONDITION[planned.phase.kind]
        n = iteration_policy_size(ctx, planned, 0)
        if repo.policy_for(session, ctx.participant.id, condition, n) is None:
            request_training(session, ctx.participant.id, [(condition, n)])


def complete_phase(session: Session, participant_id: int, phase_index: int) -> WriteAck:
    """Acknowledge an instructions or watch_robot phase (idempotent)."""
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    if phase_index < participant.phase_index:
        done = ctx.phase(phase_index)
        if done is not None and isinstance(done.phase, InstructionsPhase | WatchRobotPhase):
            return WriteAck(duplicate=True)
    planned = require_phase(ctx, phase_index, (InstructionsPhase, WatchRobotPhase))
    if isinstance(planned.phase, WatchRobotPhase):
        watched = filled_slots(repo.phase_trajectories(session, participant_id, phase_index))
        if len(watched) < planned.phase.n:
            raise Conflict(f"watch {planned.phase.n} robot rollouts first ({len(watched)} so far)")
    touch(participant)
    advance(session, ctx)
    return WriteAck(duplicate=False)


def accept(
    session: Session,
    ctx: ParticipantContext,
    planned: PlannedPhase,
    traj: Trajectory,
    phase_trajectories: Sequence[Trajectory] | None = None,
) -> None:
    """The trajectory fills its slot; trigger training and advance as the protocol says.

    `phase_trajectories`: the phase's trajectories, when the caller has just loaded them in
    this session (the same objects, so they show `traj`'s new flags); an episode's finish
    then loads the phase's rows once, not twice, on the writer thread that every live
    socket shares."""
    traj.kept = True
    traj.accepted = True
    session.flush()
    if traj.kind in repo.DEMO_KINDS:
        maybe_train(session, ctx, traj)
    if phase_trajectories is None:
        phase_trajectories = repo.phase_trajectories(session, ctx.participant.id, planned.index)
    filled = filled_slots(phase_trajectories)
    if len(filled) >= slot_count(planned.phase, session, ctx, planned):
        advance(session, ctx)


def maybe_train(session: Session, ctx: ParticipantContext, traj: Trajectory) -> None:
    checkpoints = ctx.protocol.training_checkpoints()
    counts = demo_counts(session, ctx.participant.id)
    targets = [(c, counts[c]) for c in traj.conditions if counts[c] in checkpoints.get(c, ())]
    if targets:
        request_training(session, ctx.participant.id, targets)


def ensure_final_trainings(
    session: Session, ctx: ParticipantContext, phase: TrainEvaluatePhase
) -> None:
    targets = [
        (c, n)
        for c in phase.conditions
        for n in phase.at_demos
        if repo.policy_for(session, ctx.participant.id, c, n) is None
    ]
    if targets:
        request_training(session, ctx.participant.id, targets)


def final_evaluations_done(
    session: Session, ctx: ParticipantContext, phase: TrainEvaluatePhase
) -> bool:
    for c in phase.conditions:
        for n in phase.at_demos:
            policy = repo.policy_for(session, ctx.participant.id, c, n)
            if policy is None or not evaluation_complete(session, policy.id):
                return False
    return True


def on_evaluations_recorded(session: Session, participant_id: int) -> None:
    """Called by the worker: a participant waiting in train_evaluate may now be done."""
    participant = get_participant(session, participant_id)
    if participant.status != ParticipantStatus.ACTIVE:
        return
    ctx = context_of(session, participant)
    planned = ctx.current
    if (
        planned is not None
        and isinstance(planned.phase, TrainEvaluatePhase)
        and final_evaluations_done(session, ctx, planned.phase)
    ):
        advance(session, ctx)
