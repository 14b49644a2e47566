"""The job queue: training and evaluation jobs in the study database, claimed by workers.

Claiming: on PostgreSQL ``SELECT … FOR UPDATE SKIP LOCKED`` lets any number of workers on
any machines take different jobs; on SQLite every transaction begins IMMEDIATE, so the
claim's read and update are serialised by the database lock.

Leases: a claimed job carries ``lease_owner``, ``lease_expires_at`` and its attempt number.
The worker heartbeats while it runs; a job whose lease expired (the worker was killed or
hung) is claimed again with the attempt number incremented. Every write a worker makes
about its job (progress, completion, failure) is fenced by ``(lease_owner, attempts)``: a
worker that lost its lease can neither report the job done nor overwrite the retry.
Results (policy rows, evaluation rows, :mod:`lfd_study.study.training.jobs`) are
written in the same transaction as the fenced completion, so a job is done exactly when
its results exist.

A failed attempt is retried after a back-off (`Job.retry_backoff_s` · 2^(retry-1), at
most :data:`MAX_BACKOFF_S`; `not_before` holds the job until then) up to `max_attempts`,
both set from the protocol (`Settings.jobs`). A job that failed for good goes back to the
queue only through :func:`requeue`, the one place that says what a fresh start of a job
resets: from the dashboard's Retry button or ``lfd-study jobs retry`` (:func:`retry_job`).
"""

from __future__ import annotations

import datetime as dt
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import and_, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from lfd_study.db.models import Job, JobKind, JobStatus, utcnow
from lfd_study.study import repository as repo
from lfd_study.study.errors import Conflict, NotFound
from lfd_study.study.kernel.audit import audit

log = logging.getLogger(__name__)

TRAIN_PRIORITY = 10
EVALUATE_PRIORITY = 20
DEFAULT_LEASE_S = 30.0
MAX_BACKOFF_S = 600.0


class LeaseLostError(RuntimeError):
    """This worker's claim on the job expired and someone else may own it now."""


@dataclass(frozen=True)
class ClaimedJob:
    id: int
    kind: JobKind
    payload: dict[str, Any]
    attempt: int
    worker_id: str
    participant_id: int | None


# --- inserting (inside the caller's transaction) -------------------------------------------


def insert_job(session: Session, job: Job) -> Job:
    """Insert under a savepoint: a concurrent insert of the same dedupe key wins cleanly."""
    try:
        with session.begin_nested():
            session.add(job)
            session.flush()
    except IntegrityError:
        existing = repo.job_by_key(session, job.dedupe_key)
        if existing is None:  # pragma: no cover
            raise
        return existing
    return job


# --- claiming, heartbeats, completion (fenced by lease owner and attempt) -----------------


def claim_next(
    session: Session,
    worker_id: str,
    *,
    lease_s: float = DEFAULT_LEASE_S,
    kinds: tuple[JobKind, ...] | None = None,
) -> ClaimedJob | None:
    """Claim the most urgent queued job, or one whose lease expired (a dead worker's)."""
    now = utcnow()
    while True:
        query = (
            select(Job)
            .where(
                or_(
                    and_(
                        Job.status == JobStatus.QUEUED,
                        or_(Job.not_before.is_(None), Job.not_before <= now),
                    ),
                    and_(Job.status == JobStatus.RUNNING, Job.lease_expires_at < now),
                )
            )
            .order_by(Job.priority, Job.id)
            .limit(1)
            .with_for_update(skip_locked=True)
        )
        if kinds:
            query = query.where(Job.kind.in_(kinds))
        job = session.scalars(query).one_or_none()
        if job is None:
            return None
        if job.status == JobStatus.RUNNING:
            log.warning("job %s: lease of %s expired; retrying", job.id, job.lease_owner)
        if job.attempts >= job.max_attempts:
            job.status = JobStatus.FAILED
            job.error = (job.error or "") + f"\ngave up after {job.attempts} attempts"
            job.finished_at = now
            job.lease_owner = None
            session.flush()
            continue
        job.status = JobStatus.RUNNING
        job.attempts += 1
        job.lease_owner = worker_id
        job.lease_expires_at = now + dt.timedelta(seconds=lease_s)
        job.heartbeat_at = now
        job.started_at = now
        job.not_before = None
        job.progress = None
        session.flush()
        return ClaimedJob(
            job.id, job.kind, dict(job.payload), job.attempts, worker_id, job.participant_id
        )


def _fenced(claim: ClaimedJob) -> Any:
    return and_(
        Job.id == claim.id,
        Job.status == JobStatus.RUNNING,
        Job.lease_owner == claim.worker_id,
        Job.attempts == claim.attempt,
    )


def heartbeat(
    session: Session,
    claim: ClaimedJob,
    *,
    lease_s: float = DEFAULT_LEASE_S,
    progress: dict[str, Any] | None = None,
) -> bool:
    """Extend the lease (and store progress); False when the lease was lost."""
    now = utcnow()
    values: dict[str, Any] = {
        "heartbeat_at": now,
        "lease_expires_at": now + dt.timedelta(seconds=lease_s),
    }
    if progress is not None:
        values["progress"] = progress
    result = session.execute(
        update(Job)
        .where(_fenced(claim))
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    return bool(result.rowcount)  # type: ignore[attr-defined]


def complete(session: Session, claim: ClaimedJob, result: dict[str, Any]) -> None:
    """Mark the job done; raises :class:`LeaseLostError` when this worker no longer owns it."""
    outcome = session.execute(
        update(Job)
        .where(_fenced(claim))
        .values(status=JobStatus.DONE, result=result, finished_at=utcnow(), lease_owner=None)
        .execution_options(synchronize_session=False)
    )
    if not outcome.rowcount:  # type: ignore[attr-defined]
        raise LeaseLostError(f"job {claim.id}: lease lost before completion")
    session.expire_all()


def backoff_s(job: Job) -> float:
    """How long the job waits before its next attempt (after `job.attempts` have failed)."""
    return float(min(MAX_BACKOFF_S, job.retry_backoff_s * 2 ** max(0, job.attempts - 1)))


def fail(session: Session, claim: ClaimedJob, error: str) -> bool:
    """Requeue the job after its back-off (or fail it for good after max_attempts).

    False if the lease was lost."""
    job = session.get(Job, claim.id)
    if job is None or job.lease_owner != claim.worker_id or job.attempts != claim.attempt:
        return False
    retry = job.attempts < job.max_attempts
    job.status = JobStatus.QUEUED if retry else JobStatus.FAILED
    job.error = error[-4000:]
    job.lease_owner = None
    job.lease_expires_at = None
    if retry:
        job.not_before = utcnow() + dt.timedelta(seconds=backoff_s(job))
    else:
        job.finished_at = utcnow()
        log.error("job %s failed for good after %s attempts", job.id, job.attempts)
    session.flush()
    return True


def retry_job(session: Session, job_id: int, *, actor: str, reason: str) -> Job:
    """An experimenter requeues a job that failed for good (audited; attempts start again)."""
    job = session.get(Job, job_id)
    if job is None:
        raise NotFound(f"job {job_id} does not exist")
    if job.status != JobStatus.FAILED:
        raise Conflict(f"job {job_id} is {job.status.value}, not failed")
    previous_error = (job.error or "")[-500:]
    requeue(job)
    audit(
        session,
        actor,
        "job.retry",
        study_id=job.study_id,
        participant_id=job.participant_id,
        job_id=job_id,
        reason=reason,
        previous_error=previous_error,
    )
    session.flush()
    return job


def requeue(job: Job) -> None:
    """Queue `job` afresh: attempts start again and no lease, error or finish time is left."""
    job.status = JobStatus.QUEUED
    job.attempts = 0
    job.error = None
    job.lease_owner = None
    job.lease_expires_at = None
    job.not_before = None
    job.finished_at = None


def list_jobs(session: Session, *, failed_only: bool = False, limit: int = 200) -> Sequence[Job]:
    """The newest jobs (only those failed for good with `failed_only`)."""
    query = select(Job).order_by(Job.id.desc()).limit(limit)
    if failed_only:
        query = query.where(Job.status == JobStatus.FAILED)
    return session.scalars(query).all()


def job_progress(session: Session, job_id: int) -> dict[str, Any] | None:
    job = session.get(Job, job_id)
    return (
        None
        if job is None
        else {"status": job.status.value, "attempts": job.attempts, "progress": job.progress}
    )
