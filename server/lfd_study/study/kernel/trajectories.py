"""What callers are told about a trajectory, and the slot bookkeeping shared by its features.

A phase has a number of *slots* (demonstrations to give, rollouts to label); each attempt
at a slot is a trajectory row, and a slot is filled by the trajectory that is ``kept``.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

from sqlalchemy.orm import Session

from lfd_study.db.models import (
    Trajectory,
    TrajectoryKind,
    TrajectoryStatus,
    utcnow,
)
from lfd_study.study import repository as repo
from lfd_study.study.errors import Conflict, InvalidInput, NotFound


@dataclass(frozen=True)
class TrajectoryInfo:
    """A trajectory as a caller resumes it: ``next_t`` is the first step not yet stored."""

    trajectory_id: int
    kind: str
    phase_index: int
    slot: int
    attempt: int
    iteration: int | None
    initial_state: str
    next_t: int
    status: str
    policy_id: int | None = None


@dataclass(frozen=True)
class FinishResult:
    """The answer to closing a trajectory (teleoperated, or labelled)."""

    trajectory_id: int
    status: str
    success: bool | None
    kept: bool
    awaiting_decision: bool
    duplicate: bool


def owned_trajectory(session: Session, participant_id: int, trajectory_id: int) -> Trajectory:
    """The participant's trajectory; another participant's reads exactly like a missing one
    (ids leak nothing)."""
    traj = repo.get_trajectory(session, trajectory_id)
    if traj is None or traj.participant_id != participant_id:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    return traj


def trajectory_info(session: Session, traj: Trajectory, *, new: bool = False) -> TrajectoryInfo:
    """What a client is told of a trajectory; `new`: inserted by this unit of work, so it
    has no steps to look for (an episode's start, on the one writer thread)."""
    top = None if new else repo.max_step_t(session, traj.id)
    return TrajectoryInfo(
        trajectory_id=traj.id,
        kind=traj.kind.value,
        phase_index=traj.phase_index,
        slot=traj.slot,
        attempt=traj.attempt,
        iteration=traj.iteration,
        initial_state=traj.initial_state,
        next_t=0 if top is None else top + 1,
        status=traj.status.value,
        policy_id=traj.policy_id,
    )


def finish_result(traj: Trajectory, *, duplicate: bool) -> FinishResult:
    awaiting = (
        traj.status == TrajectoryStatus.COMPLETE
        and not traj.accepted
        and traj.discard_reason is None
    )
    return FinishResult(traj.id, traj.status.value, traj.success, traj.kept, awaiting, duplicate)


def trajectory_to_finish(
    session: Session,
    trajectory_id: int,
    success: object,
    *,
    kinds: Collection[TrajectoryKind],
    not_this_kind: str,
) -> Trajectory | FinishResult:
    """The checks every finish starts with: the trajectory exists, `success` is a bool and the
    trajectory is one of `kinds` (else `not_this_kind`, with ``{kind}``, is the refusal).

    A trajectory already finished with the same outcome gives its `FinishResult` (a resent
    finish is idempotent); one finished otherwise, or interrupted, is a conflict. What is
    left to the caller is an open trajectory.
    """
    traj = repo.get_trajectory(session, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    if not isinstance(success, bool):
        raise InvalidInput("success must be true or false")
    if traj.kind not in kinds:
        raise InvalidInput(not_this_kind.format(kind=traj.kind.value))
    if traj.status == TrajectoryStatus.COMPLETE:
        if traj.success != success:
            raise Conflict(
                f"trajectory {trajectory_id} was already finished with success={traj.success}"
            )
        return finish_result(traj, duplicate=True)
    if traj.status == TrajectoryStatus.INCOMPLETE:
        raise Conflict(f"trajectory {trajectory_id} was interrupted ({traj.discard_reason})")
    return traj


def mark_incomplete(traj: Trajectory, reason: str) -> None:
    """Cut off a trajectory (crash, withdrawal): its steps stay, its slot starts afresh."""
    traj.status = TrajectoryStatus.INCOMPLETE
    traj.kept = False
    traj.discard_reason = reason
    traj.finished_at = utcnow()


def pending_review(trajectories: Sequence[Trajectory]) -> Trajectory | None:
    """An unsuccessful demo waiting for the participant's redo-or-keep decision."""
    for traj in trajectories:
        if (
            traj.status == TrajectoryStatus.COMPLETE
            and not traj.kept
            and not traj.accepted
            and traj.discard_reason is None
        ):
            return traj
    return None
