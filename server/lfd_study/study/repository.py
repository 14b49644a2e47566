"""Queries of the study store. Services call these; nothing here commits."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from sqlalchemy import ColumnElement, event, func, select
from sqlalchemy.orm import ORMExecuteState, Session

from lfd_study.db.models import (
    Driver,
    Evaluation,
    Job,
    JobKind,
    JobStatus,
    Label,
    OrderAssignment,
    Participant,
    ParticipantSession,
    PhaseProgress,
    Policy,
    QuestionnaireAnswer,
    Step,
    Study,
    Trajectory,
    TrajectoryKind,
    TrajectoryStatus,
)
from lfd_study.db.remote_models import CheckResult, InteractionEvent

DEMO_KINDS = (TrajectoryKind.HC_DEMO, TrajectoryKind.RC_ROLLOUT, TrajectoryKind.HG_ROLLOUT)

T = TypeVar("T")

#: `Session.info` key of the reads a unit of work remembers inside `remembering`.
_REMEMBERED = "lfd_study.remembered_reads"


@contextlib.contextmanager
def remembering(session: Session) -> Iterator[None]:
    """Inside this block `current_order` and `phase_trajectories` answer a repeated call
    from the rows they last read, until anything is written.

    An episode's start asks for both twice (the participant's task, then the start
    itself), on the one database thread that every live socket shares, and the phase's
    rows grow with its trajectories: a start cost 4.8 ms of CPU over a phase's first 40
    trajectories and 12.9 ms over its 160th to 200th (issue 14). A second query would read
    the same rows: the caller holds the participant (SQLite's write lock, or on PostgreSQL
    the socket's session row), the memory is forgotten at every flush, every ORM write
    statement and the transaction's end, and a read with changes pending runs its query
    (which flushes them first). Writes sent past the ORM (`Session.connection()`) would not
    be seen: none goes to these two tables. Outside such a block every read queries; a
    block inside another is the outer one's.
    """
    if _REMEMBERED in session.info:
        yield
        return
    session.info[_REMEMBERED] = {}
    try:
        yield
    finally:
        session.info.pop(_REMEMBERED, None)


def _remembered(session: Session, key: tuple[Any, ...], read: Callable[[], T]) -> T:
    memory: dict[tuple[Any, ...], Any] | None = session.info.get(_REMEMBERED)
    if memory is None or session.new or session.dirty or session.deleted:
        return read()
    if key not in memory:
        memory[key] = read()
    result: T = memory[key]
    return result


def _forget(session: Session) -> None:
    memory = session.info.get(_REMEMBERED)
    if memory:
        memory.clear()


@event.listens_for(Session, "after_flush")
def _forget_after_flush(session: Session, flush_context: Any) -> None:
    _forget(session)


@event.listens_for(Session, "after_transaction_end")
def _forget_after_transaction(session: Session, transaction: Any) -> None:
    _forget(session)


@event.listens_for(Session, "do_orm_execute")
def _forget_before_a_write(state: ORMExecuteState) -> None:
    if not state.is_select:
        _forget(state.session)


def get_study(session: Session, study_id: int) -> Study | None:
    return session.get(Study, study_id)


def list_studies(session: Session) -> Sequence[Study]:
    return session.scalars(select(Study).order_by(Study.id)).all()


def get_participant(session: Session, participant_id: int) -> Participant | None:
    return session.get(Participant, participant_id)


def participant_by_token_hash(session: Session, token_sha256: str) -> Participant | None:
    return session.scalars(
        select(Participant).where(Participant.token_sha256 == token_sha256)
    ).one_or_none()


def participants_of(session: Session, study_id: int) -> Sequence[Participant]:
    return session.scalars(
        select(Participant).where(Participant.study_id == study_id).order_by(Participant.enrol_seq)
    ).all()


def next_enrol_seq(session: Session, study_id: int) -> int:
    current = session.scalar(
        select(func.max(Participant.enrol_seq)).where(Participant.study_id == study_id)
    )
    return 0 if current is None else current + 1


def current_order(session: Session, participant_id: int) -> OrderAssignment | None:
    return _remembered(
        session,
        ("current_order", participant_id),
        lambda: session.scalars(
            select(OrderAssignment)
            .where(OrderAssignment.participant_id == participant_id)
            .order_by(OrderAssignment.seq.desc())
            .limit(1)
        ).one_or_none(),
    )


def phase_progress(session: Session, participant_id: int, phase_index: int) -> PhaseProgress | None:
    return session.scalars(
        select(PhaseProgress).where(
            PhaseProgress.participant_id == participant_id,
            PhaseProgress.phase_index == phase_index,
        )
    ).one_or_none()


def active_session(session: Session, participant_id: int) -> ParticipantSession | None:
    return session.scalars(
        select(ParticipantSession).where(ParticipantSession.active_participant_id == participant_id)
    ).one_or_none()


def get_trajectory(session: Session, trajectory_id: int) -> Trajectory | None:
    return session.get(Trajectory, trajectory_id)


def phase_trajectories(
    session: Session, participant_id: int, phase_index: int
) -> Sequence[Trajectory]:
    return _remembered(
        session,
        ("phase_trajectories", participant_id, phase_index),
        lambda: session.scalars(
            select(Trajectory)
            .where(
                Trajectory.participant_id == participant_id,
                Trajectory.phase_index == phase_index,
            )
            .order_by(Trajectory.slot, Trajectory.attempt)
        ).all(),
    )


def recording_trajectories(session: Session) -> Sequence[Trajectory]:
    return session.scalars(
        select(Trajectory).where(Trajectory.status == TrajectoryStatus.RECORDING)
    ).all()


def _kept_demo(participant_id: int) -> tuple[ColumnElement[bool], ...]:
    """The filter of the participant's kept demonstrations (HC demos, labelled RC and HG
    rollouts)."""
    return (
        Trajectory.participant_id == participant_id,
        Trajectory.kind.in_(DEMO_KINDS),
        Trajectory.kept.is_(True),
    )


def kept_demos(session: Session, participant_id: int) -> Sequence[Trajectory]:
    """Kept demonstrations (HC demos and labelled RC rollouts) in collection order."""
    return session.scalars(
        select(Trajectory)
        .where(*_kept_demo(participant_id))
        .order_by(Trajectory.phase_index, Trajectory.slot)
    ).all()


def kept_demo_conditions(session: Session, participant_id: int) -> Sequence[list[str]]:
    """The conditions of each kept demonstration (what `kept_demos` would give, read as one
    column: an episode's finish counts them, and the rows grow with the study)."""
    return session.scalars(select(Trajectory.conditions).where(*_kept_demo(participant_id))).all()


def participant_trajectories(session: Session, participant_id: int) -> Sequence[Trajectory]:
    return session.scalars(
        select(Trajectory)
        .where(Trajectory.participant_id == participant_id)
        .order_by(Trajectory.id)
    ).all()


def has_trajectory(
    session: Session, participant_id: int, kinds: Sequence[TrajectoryKind], status: TrajectoryStatus
) -> bool:
    """Whether the participant has a trajectory of one of `kinds` in `status` (one EXISTS:
    asked on every task read, it used to load all of the participant's trajectories)."""
    return bool(
        session.scalar(
            select(
                select(Trajectory.id)
                .where(
                    Trajectory.participant_id == participant_id,
                    Trajectory.kind.in_(kinds),
                    Trajectory.status == status,
                )
                .exists()
            )
        )
    )


def max_step_t(session: Session, trajectory_id: int) -> int | None:
    return session.scalar(select(func.max(Step.t)).where(Step.trajectory_id == trajectory_id))


def steps_between(session: Session, trajectory_id: int, t_min: int, t_max: int) -> Sequence[Step]:
    return session.scalars(
        select(Step)
        .where(Step.trajectory_id == trajectory_id, Step.t >= t_min, Step.t <= t_max)
        .order_by(Step.t)
    ).all()


def trajectory_steps(session: Session, trajectory_id: int) -> Sequence[Step]:
    return session.scalars(
        select(Step).where(Step.trajectory_id == trajectory_id).order_by(Step.t)
    ).all()


def step_at(session: Session, trajectory_id: int, t: int) -> Step | None:
    return session.scalars(
        select(Step).where(Step.trajectory_id == trajectory_id, Step.t == t)
    ).one_or_none()


def step_count(session: Session, trajectory_id: int) -> int:
    return session.scalar(select(func.count()).where(Step.trajectory_id == trajectory_id)) or 0


def label_versions(session: Session, trajectory_id: int, t: int) -> Sequence[Label]:
    return session.scalars(
        select(Label)
        .where(Label.trajectory_id == trajectory_id, Label.t == t)
        .order_by(Label.revision)
    ).all()


def latest_labels(session: Session, trajectory_id: int) -> dict[int, Label]:
    """The current (highest-revision) label for each labelled step."""
    latest: dict[int, Label] = {}
    for label in session.scalars(
        select(Label).where(Label.trajectory_id == trajectory_id).order_by(Label.t, Label.revision)
    ):
        latest[label.t] = label
    return latest


def labelled_step_count(session: Session, trajectory_id: int) -> int:
    return (
        session.scalar(
            select(func.count(func.distinct(Label.t))).where(Label.trajectory_id == trajectory_id)
        )
        or 0
    )


def questionnaire_answers(
    session: Session, participant_id: int, phase_index: int
) -> Sequence[QuestionnaireAnswer]:
    return session.scalars(
        select(QuestionnaireAnswer).where(
            QuestionnaireAnswer.participant_id == participant_id,
            QuestionnaireAnswer.phase_index == phase_index,
        )
    ).all()


def policy_for(
    session: Session, participant_id: int, condition: str, n_demos: int
) -> Policy | None:
    return session.scalars(
        select(Policy).where(
            Policy.participant_id == participant_id,
            Policy.condition == condition,
            Policy.n_demos == n_demos,
        )
    ).one_or_none()


def participant_policies(session: Session, participant_id: int) -> Sequence[Policy]:
    return session.scalars(
        select(Policy).where(Policy.participant_id == participant_id).order_by(Policy.id)
    ).all()


def evaluation_count(session: Session, policy_id: int) -> int:
    return session.scalar(select(func.count()).where(Evaluation.policy_id == policy_id)) or 0


def job_by_key(session: Session, dedupe_key: str, *, lock: bool = False) -> Job | None:
    """The job for a dedupe key; ``lock`` takes its row lock (PostgreSQL) before a merge,
    so a worker completing it concurrently is serialised with us."""
    query = select(Job).where(Job.dedupe_key == dedupe_key)
    if lock:
        query = query.with_for_update().execution_options(populate_existing=True)
    return session.scalars(query).one_or_none()


def participant_jobs(session: Session, participant_id: int) -> Sequence[Job]:
    return session.scalars(
        select(Job).where(Job.participant_id == participant_id).order_by(Job.id)
    ).all()


def failed_jobs(session: Session, participant_id: int) -> Sequence[Job]:
    """The participant's jobs that failed for good (waiting for an experimenter's retry)."""
    query = select(Job).where(Job.participant_id == participant_id, Job.status == JobStatus.FAILED)
    return session.scalars(query.order_by(Job.id)).all()


def open_jobs(session: Session, participant_id: int, kind: JobKind | None = None) -> Sequence[Job]:
    query = select(Job).where(
        Job.participant_id == participant_id,
        Job.status.in_((JobStatus.QUEUED, JobStatus.RUNNING)),
    )
    if kind is not None:
        query = query.where(Job.kind == kind)
    return session.scalars(query.order_by(Job.id)).all()


# ----------------------------------------------------------------------------- deletion


def delete_participant_data(session: Session, participant_id: int) -> dict[str, int]:
    """Delete everything recorded *from* a participant, in foreign-key order.

    Kept: the participant row (pseudonymous code, status) and its order assignments, so the
    counterbalancing on record still adds up, and the append-only audit log.
    """
    from sqlalchemy import delete

    from lfd_study.db.models import ConsentRecord, PolicyWeights

    trajectories = select(Trajectory.id).where(Trajectory.participant_id == participant_id)
    policies = select(Policy.id).where(Policy.participant_id == participant_id)
    counts: dict[str, int] = {}
    statements = [
        ("labels", delete(Label).where(Label.trajectory_id.in_(trajectories))),
        ("steps", delete(Step).where(Step.trajectory_id.in_(trajectories))),
        ("evaluations", delete(Evaluation).where(Evaluation.policy_id.in_(policies))),
        ("trajectories", delete(Trajectory).where(Trajectory.participant_id == participant_id)),
        ("policies", delete(Policy).where(Policy.participant_id == participant_id)),
        # Weights are a function of the participant's data: none may outlive the policies.
        (
            "policy_weights",
            delete(PolicyWeights).where(PolicyWeights.sha256.not_in(select(Policy.weights_sha256))),
        ),
        ("jobs", delete(Job).where(Job.participant_id == participant_id)),
        (
            "questionnaire_answers",
            delete(QuestionnaireAnswer).where(QuestionnaireAnswer.participant_id == participant_id),
        ),
        (
            "consent_records",
            delete(ConsentRecord).where(ConsentRecord.participant_id == participant_id),
        ),
        (
            "check_results",
            delete(CheckResult).where(CheckResult.participant_id == participant_id),
        ),
        (
            "interaction_events",
            delete(InteractionEvent).where(InteractionEvent.participant_id == participant_id),
        ),
        (
            "phase_progress",
            delete(PhaseProgress).where(PhaseProgress.participant_id == participant_id),
        ),
        (
            "participant_sessions",
            delete(ParticipantSession).where(ParticipantSession.participant_id == participant_id),
        ),
    ]
    for name, statement in statements:
        result = session.execute(statement.execution_options(synchronize_session=False))
        counts[name] = int(getattr(result, "rowcount", 0) or 0)
    session.expire_all()
    return counts


def check_attempts(
    session: Session, participant_id: int, phase_index: int
) -> Sequence[CheckResult]:
    """The participant's attempts at the check phase `phase_index` (quiz), in order."""
    return session.scalars(
        select(CheckResult)
        .where(CheckResult.participant_id == participant_id, CheckResult.phase_index == phase_index)
        .order_by(CheckResult.attempt)
    ).all()


def recent_round_trips(session: Session, participant_id: int, limit: int) -> list[float]:
    """The browser-measured round trips of the participant's latest `limit` human steps."""
    rows = session.scalars(
        select(Step.round_trip_ms)
        .join(Trajectory, Trajectory.id == Step.trajectory_id)
        .where(
            Trajectory.participant_id == participant_id,
            Step.driver == Driver.HUMAN,
            Step.round_trip_ms.is_not(None),
        )
        .order_by(Step.id.desc())
        .limit(limit)
    ).all()
    return [float(r) for r in rows if r is not None]
