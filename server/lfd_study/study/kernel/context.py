"""The participant's place and the phase guard every participant-facing call goes through.

The server owns each participant's place: ``participants.phase_index`` indexes the
participant's flattened phase sequence (their counterbalanced block order applied to the
protocol). Every participant-facing call names the phase it belongs to and is refused with
:class:`WrongPhase` otherwise, which is what makes a stale tab or the back button harmless.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy.orm import Session

from lfd_study.db.models import (
    Participant,
    ParticipantSession,
    ParticipantStatus,
    Study,
    TrajectoryKind,
    utcnow,
)
from lfd_study.study import repository as repo
from lfd_study.study.errors import (
    Conflict,
    NotFound,
    WrongPhase,
)
from lfd_study.study.kernel.plans import study_plan, study_protocol
from lfd_study.study.protocol import (
    ConsistencyRelabelPhase,
    ConsistencyTeleopPhase,
    HcDemosPhase,
    HgIterationsPhase,
    PlannedPhase,
    PracticeHcPhase,
    PracticeRcPhase,
    Protocol,
    RcIterationsPhase,
    WatchRobotPhase,
)


@dataclass
class ParticipantContext:
    """A participant with their study, protocol, block order and phase plan."""

    study: Study
    participant: Participant
    protocol: Protocol
    order: list[str]
    plan: tuple[PlannedPhase, ...]

    def phase(self, index: int) -> PlannedPhase | None:
        return self.plan[index] if 0 <= index < len(self.plan) else None

    @property
    def current(self) -> PlannedPhase | None:
        return self.phase(self.participant.phase_index)


def get_study(session: Session, study_id: int) -> Study:
    study = repo.get_study(session, study_id)
    if study is None:
        raise NotFound(f"study {study_id} does not exist")
    return study


def get_participant(session: Session, participant_id: int) -> Participant:
    participant = repo.get_participant(session, participant_id)
    if participant is None:
        raise NotFound(f"participant {participant_id} does not exist")
    return participant


def context_of(session: Session, participant: Participant) -> ParticipantContext:
    study = repo.get_study(session, participant.study_id)
    if study is None:  # pragma: no cover - FK guarantees it
        raise NotFound(f"study {participant.study_id} does not exist")
    assignment = repo.current_order(session, participant.id)
    order = list(assignment.block_order) if assignment else []
    return ParticipantContext(
        study, participant, study_protocol(study), order, study_plan(study, order)
    )


def require_active(participant: Participant) -> None:
    if participant.status != ParticipantStatus.ACTIVE:
        raise Conflict(f"participant {participant.code} is {participant.status.value}")


def require_phase(
    ctx: ParticipantContext, phase_index: int, kinds: tuple[type, ...]
) -> PlannedPhase:
    require_active(ctx.participant)
    current = ctx.participant.phase_index
    if phase_index != current:
        where = ctx.phase(current)
        name = f"{where.phase.id} ({where.phase.kind})" if where else "done"
        raise WrongPhase(
            f"participant {ctx.participant.code} is in phase {current} {name}, not {phase_index}"
        )
    planned = ctx.phase(phase_index)
    if planned is None:
        raise WrongPhase(f"participant {ctx.participant.code} has finished the protocol")
    if not isinstance(planned.phase, kinds):
        wanted = "/".join(k.model_fields["kind"].annotation.__args__[0] for k in kinds)  # type: ignore[attr-defined]
        raise WrongPhase(
            f"phase {phase_index} ({planned.phase.id}) is a {planned.phase.kind} phase, "
            f"not {wanted}"
        )
    return planned


def touch(participant: Participant) -> None:
    participant.last_activity_at = utcnow()


def actor_of(participant: Participant) -> str:
    return f"participant:{participant.code}"


#: The phases whose trajectories the participant drives, the robot drives, and labels.
TELEOP_PHASES = (PracticeHcPhase, HcDemosPhase, ConsistencyTeleopPhase)
ROBOT_PHASES = (WatchRobotPhase, PracticeRcPhase, RcIterationsPhase)
LABEL_PHASES = (PracticeRcPhase, RcIterationsPhase, ConsistencyRelabelPhase)
#: The robot drives, the participant takes over and hands back (HG-DAgger).
INTERVENTION_PHASES = (HgIterationsPhase,)
TRAJECTORY_KIND = {
    "practice_hc": TrajectoryKind.PRACTICE_HC,
    "hc_demos": TrajectoryKind.HC_DEMO,
    "consistency_teleop": TrajectoryKind.CONSISTENCY_TELEOP,
    "watch_robot": TrajectoryKind.WATCH_ROBOT,
    "practice_rc": TrajectoryKind.PRACTICE_RC,
    "rc_iterations": TrajectoryKind.RC_ROLLOUT,
    "hg_iterations": TrajectoryKind.HG_ROLLOUT,
    "consistency_relabel": TrajectoryKind.CONSISTENCY_RELABEL,
}
LABELLABLE = (
    TrajectoryKind.PRACTICE_RC,
    TrajectoryKind.RC_ROLLOUT,
    TrajectoryKind.CONSISTENCY_RELABEL,
)
HUMAN_DRIVEN = (
    TrajectoryKind.PRACTICE_HC,
    TrajectoryKind.HC_DEMO,
    TrajectoryKind.CONSISTENCY_TELEOP,
)
#: Trajectories in which each step says who drove it (robot or participant).
SHARED_DRIVING = (TrajectoryKind.HG_ROLLOUT,)


def end_session(ps: ParticipantSession, reason: str) -> None:
    ps.active_participant_id = None
    ps.ended_at = utcnow()
    ps.end_reason = reason
