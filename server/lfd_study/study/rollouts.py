"""Robot rollouts (watch_robot, practice_rc, rc_iterations): plan, run, store.

Planning reads, running touches no database (a rollout of a CNN policy takes long enough
that holding a write transaction over it would stall every participant's step commits),
storing writes the whole rollout in one transaction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any
from typing import Protocol as TypingProtocol

from sqlalchemy.orm import Session

from lfd_study.db.models import (
    Driver,
    Policy,
    Trajectory,
    TrajectoryKind,
    TrajectoryStatus,
    utcnow,
)
from lfd_study.sim.rollout import Rollout
from lfd_study.study import repository as repo
from lfd_study.study.errors import (
    Conflict,
    InvalidInput,
    NotFound,
    TrainingPending,
)
from lfd_study.study.kernel.context import (
    ROBOT_PHASES,
    TRAJECTORY_KIND,
    context_of,
    get_participant,
    require_phase,
)
from lfd_study.study.kernel.slots import (
    filled_slots,
    iteration_policy_size,
    next_slot,
)
from lfd_study.study.kernel.steps import (
    StepIn,
    record_steps,
)
from lfd_study.study.kernel.streams import initial_state
from lfd_study.study.kernel.trajectories import (
    TrajectoryInfo,
    trajectory_info,
)
from lfd_study.study.protocol import (
    RcIterationsPhase,
    WatchRobotPhase,
)


@dataclass(frozen=True)
class RobotRolloutPlan:
    participant_id: int
    phase_index: int
    kind: str
    slot: int
    attempt: int
    iteration: int | None
    initial_state: str
    initial_state_seed: int
    policy_id: int | None
    #: The policy's weights by content hash (`training.weights`), and a pre-0400 row's file.
    policy_sha256: str | None
    policy_legacy_path: str | None
    policy_preset: str | None
    settings: dict[str, Any]
    existing_trajectory_id: int | None = None


class RobotRolloutRuntime(TypingProtocol):
    """What robot rollouts need from the simulator and the learner (see study.robots)."""

    def run(self, plan: RobotRolloutPlan) -> Rollout: ...


def plan_robot_rollout(session: Session, participant_id: int, phase_index: int) -> RobotRolloutPlan:
    """What the next robot rollout of this phase is (reads only; nothing is written)."""
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    planned = require_phase(ctx, phase_index, ROBOT_PHASES)
    phase = planned.phase
    trajectories = repo.phase_trajectories(session, participant_id, phase_index)
    settings = ctx.protocol.settings.model_dump(mode="json")
    for traj in trajectories:
        if (
            traj.status == TrajectoryStatus.COMPLETE
            and not traj.kept
            and traj.discard_reason is None
        ):
            return RobotRolloutPlan(
                participant_id,
                phase_index,
                traj.kind.value,
                traj.slot,
                traj.attempt,
                traj.iteration,
                traj.initial_state,
                traj.initial_state_seed,
                traj.policy_id,
                None,
                None,
                None,
                settings,
                existing_trajectory_id=traj.id,
            )
    filled = filled_slots(trajectories)
    slot = next_slot(filled)
    if isinstance(phase, WatchRobotPhase) and slot >= phase.n:
        raise Conflict("all robot rollouts of this phase have been shown")
    iteration: int | None = None
    policy: Policy | None = None
    if isinstance(phase, RcIterationsPhase):
        iteration = slot // phase.n
        n = iteration_policy_size(ctx, planned, iteration)
        policy = repo.policy_for(session, participant_id, "rc", n)
        if policy is None:
            raise TrainingPending(f"policy θ_{iteration} ({n} demos) is still being trained")
    attempt = sum(1 for t in trajectories if t.slot == slot)
    state, seed = initial_state(ctx, phase_index, slot)
    return RobotRolloutPlan(
        participant_id=participant_id,
        phase_index=phase_index,
        kind=TRAJECTORY_KIND[phase.kind].value,
        slot=slot,
        attempt=attempt,
        iteration=iteration,
        initial_state=state,
        initial_state_seed=seed,
        policy_id=policy.id if policy else None,
        policy_sha256=policy.weights_sha256 if policy else None,
        policy_legacy_path=policy.weights_path if policy else None,
        policy_preset=policy.preset if policy else None,
        settings=settings,
    )


def execute_rollout(plan: RobotRolloutPlan, runtime: RobotRolloutRuntime) -> Rollout:
    """Run the rollout a plan describes (no database access: keep it out of transactions)."""
    return runtime.run(plan)


def store_robot_rollout(
    session: Session, plan: RobotRolloutPlan, result: Rollout | None
) -> TrajectoryInfo:
    """Store a robot rollout in one transaction (all its steps, complete).

    Step `t` is (`result.states[t]`, `result.controls[t]`): the state the robot chose its
    control in, the frame a labeller is shown at `t` (`sim.rollout`'s convention). `result`
    may be None for a plan that names an existing trajectory.
    """
    if plan.existing_trajectory_id is not None:
        traj = repo.get_trajectory(session, plan.existing_trajectory_id)
        if traj is None:  # pragma: no cover
            raise NotFound(f"trajectory {plan.existing_trajectory_id} does not exist")
        return trajectory_info(session, traj)
    participant = get_participant(session, plan.participant_id)
    ctx = context_of(session, participant)
    planned = require_phase(ctx, plan.phase_index, ROBOT_PHASES)
    for traj in repo.phase_trajectories(session, plan.participant_id, plan.phase_index):
        if traj.slot == plan.slot and traj.attempt == plan.attempt:
            return trajectory_info(session, traj)  # a concurrent request stored it first
    if result is None or result.steps == 0:
        raise InvalidInput("a robot rollout needs at least one step")
    kind = TrajectoryKind(plan.kind)
    traj = Trajectory(
        participant_id=plan.participant_id,
        phase_index=plan.phase_index,
        phase_id=planned.phase.id,
        kind=kind,
        conditions=list(planned.conditions),
        iteration=plan.iteration,
        slot=plan.slot,
        attempt=plan.attempt,
        initial_state=plan.initial_state,
        initial_state_seed=plan.initial_state_seed,
        policy_id=plan.policy_id,
        status=TrajectoryStatus.RECORDING,
        success=result.success,
    )
    session.add(traj)
    session.flush()
    record_steps(
        session,
        traj.id,
        [
            StepIn(
                t=t,
                state=state,
                control=(float(u[0]), float(u[1])),
                driver=Driver.ROBOT.value,
            )
            for t, (state, u) in enumerate(result.pairs())
        ],
    )
    traj.status = TrajectoryStatus.COMPLETE
    traj.finished_at = utcnow()
    if kind == TrajectoryKind.WATCH_ROBOT:
        traj.kept = True
        traj.accepted = True
    session.flush()
    return trajectory_info(session, traj)
