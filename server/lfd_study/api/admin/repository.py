"""Queries of the dashboard (accounts, sessions, and the read side of the study store).

The study engine's own repository (`lfd_study.study.repository`) is reused where it has the
query; what is here is what only the dashboard needs. Nothing here commits.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence

from sqlalchemy import case, func, select, update
from sqlalchemy.orm import Session

from lfd_study.db.admin_models import AdminLoginAttempt, AdminSession, ExperimenterAccount
from lfd_study.db.models import (
    AuditEvent,
    Evaluation,
    Job,
    JobKind,
    Label,
    OrderAssignment,
    Participant,
    Policy,
    Step,
    Study,
    Trajectory,
    TrajectoryStatus,
    utcnow,
)

# ---------------------------------------------------------------------------- accounts


def account_by_username(session: Session, username: str) -> ExperimenterAccount | None:
    return session.scalars(
        select(ExperimenterAccount).where(ExperimenterAccount.username == username)
    ).one_or_none()


def session_by_token_hash(session: Session, token_sha256: str) -> AdminSession | None:
    return session.scalars(
        select(AdminSession).where(AdminSession.token_sha256 == token_sha256)
    ).one_or_none()


def revoke_sessions_of(session: Session, account_id: int) -> None:
    session.execute(
        update(AdminSession)
        .where(AdminSession.account_id == account_id, AdminSession.revoked_at.is_(None))
        .values(revoked_at=utcnow())
    )


def recent_failures(session: Session, username: str, since: dt.datetime) -> int:
    """Failed logins for `username` since `since` and since its last successful login."""
    last_success = session.scalar(
        select(func.max(AdminLoginAttempt.at)).where(
            AdminLoginAttempt.username == username, AdminLoginAttempt.success.is_(True)
        )
    )
    start = max(since, last_success) if last_success is not None else since
    return (
        session.scalar(
            select(func.count()).where(
                AdminLoginAttempt.username == username,
                AdminLoginAttempt.success.is_(False),
                AdminLoginAttempt.at > start,
            )
        )
        or 0
    )


def record_attempt(session: Session, username: str, *, success: bool) -> None:
    session.add(AdminLoginAttempt(username=username, success=success))
    session.flush()


# ------------------------------------------------------------------------------ studies


def studies_with_counts(session: Session) -> Sequence[tuple[Study, int]]:
    counts = (
        select(Participant.study_id, func.count().label("n"))
        .group_by(Participant.study_id)
        .subquery()
    )
    rows = session.execute(
        select(Study, func.coalesce(counts.c.n, 0))
        .outerjoin(counts, counts.c.study_id == Study.id)
        .order_by(Study.id.desc())
    ).all()
    return [(study, int(n)) for study, n in rows]


def participant_count(session: Session, study_id: int) -> int:
    return session.scalar(select(func.count()).where(Participant.study_id == study_id)) or 0


def order_history(session: Session, participant_ids: Sequence[int]) -> Sequence[OrderAssignment]:
    if not participant_ids:
        return []
    return session.scalars(
        select(OrderAssignment)
        .where(OrderAssignment.participant_id.in_(participant_ids))
        .order_by(OrderAssignment.participant_id, OrderAssignment.seq)
    ).all()


def recording_trajectory(session: Session, participant_id: int) -> Trajectory | None:
    return session.scalars(
        select(Trajectory)
        .where(
            Trajectory.participant_id == participant_id,
            Trajectory.status == TrajectoryStatus.RECORDING,
        )
        .order_by(Trajectory.id.desc())
        .limit(1)
    ).one_or_none()


def latest_trajectory(session: Session, participant_id: int) -> Trajectory | None:
    return session.scalars(
        select(Trajectory)
        .where(Trajectory.participant_id == participant_id)
        .order_by(Trajectory.id.desc())
        .limit(1)
    ).one_or_none()


def step_counts(session: Session, trajectory_ids: Sequence[int]) -> dict[int, int]:
    if not trajectory_ids:
        return {}
    rows = session.execute(
        select(Step.trajectory_id, func.count())
        .where(Step.trajectory_id.in_(trajectory_ids))
        .group_by(Step.trajectory_id)
    ).all()
    return {int(tid): int(n) for tid, n in rows}


def labelled_counts(session: Session, trajectory_ids: Sequence[int]) -> dict[int, int]:
    if not trajectory_ids:
        return {}
    rows = session.execute(
        select(Label.trajectory_id, func.count(func.distinct(Label.t)))
        .where(Label.trajectory_id.in_(trajectory_ids))
        .group_by(Label.trajectory_id)
    ).all()
    return {int(tid): int(n) for tid, n in rows}


def steps_after(session: Session, trajectory_id: int, after_t: int, limit: int) -> Sequence[Step]:
    return session.scalars(
        select(Step)
        .where(Step.trajectory_id == trajectory_id, Step.t > after_t)
        .order_by(Step.t)
        .limit(limit)
    ).all()


def evaluation_stats(session: Session, policy_ids: Sequence[int]) -> dict[int, tuple[int, int]]:
    """policy id -> (evaluations, successes)."""
    if not policy_ids:
        return {}
    rows = session.execute(
        select(
            Evaluation.policy_id,
            func.count(),
            func.sum(case((Evaluation.success.is_(True), 1), else_=0)),
        )
        .where(Evaluation.policy_id.in_(policy_ids))
        .group_by(Evaluation.policy_id)
    ).all()
    return {int(pid): (int(n), int(s or 0)) for pid, n, s in rows}


def jobs_of_participants(session: Session, participant_ids: Sequence[int]) -> Sequence[Job]:
    if not participant_ids:
        return []
    return session.scalars(
        select(Job).where(Job.participant_id.in_(participant_ids)).order_by(Job.id)
    ).all()


def evaluation_jobs(session: Session, participant_id: int) -> Sequence[Job]:
    return session.scalars(
        select(Job)
        .where(Job.participant_id == participant_id, Job.kind == JobKind.EVALUATE_POLICY)
        .order_by(Job.id)
    ).all()


def get_policy(session: Session, policy_id: int) -> Policy | None:
    return session.get(Policy, policy_id)


# -------------------------------------------------------------------------------- audit


def audit_page(
    session: Session, study_id: int | None, before_id: int | None, limit: int
) -> Sequence[AuditEvent]:
    query = select(AuditEvent)
    if study_id is not None:
        query = query.where(AuditEvent.study_id == study_id)
    if before_id is not None:
        query = query.where(AuditEvent.id < before_id)
    return session.scalars(query.order_by(AuditEvent.id.desc()).limit(limit)).all()
