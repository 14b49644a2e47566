"""Training and evaluation jobs: a table in the study database, claimed by workers.

Claiming: on PostgreSQL ``SELECT … FOR UPDATE SKIP LOCKED`` lets any number of workers on
any machines take different jobs; on SQLite every transaction begins IMMEDIATE, so the
claim's read and update are serialised by the database lock.

Leases: a claimed job carries ``lease_owner``, ``lease_expires_at`` and its attempt number.
The worker heartbeats while it runs; a job whose lease expired (the worker was killed or
hung) is claimed again with the attempt number incremented. Every write a worker makes
about its job (progress, completion, failure) is fenced by ``(lease_owner, attempts)``: a
worker that lost its lease can neither report the job done nor overwrite the retry.
Results (policy rows, evaluation rows) are written in the same transaction as the fenced
completion, so a job is done exactly when its results exist.

Weights files are written to a temporary file, fsynced and renamed to a name derived from
their content hash before the row naming them is committed: a row never points at a
partial file (an orphaned file after a crash is harmless).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import logging
import os
import socket
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import and_, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import (
    Evaluation,
    Job,
    JobKind,
    JobStatus,
    Policy,
    Study,
    Trajectory,
    TrajectoryKind,
    utcnow,
)
from lfd_study.study import repository as repo
from lfd_study.study.backends import DemoTrajectory, LearningBackend, TrainProgress
from lfd_study.study.protocol import Settings

log = logging.getLogger(__name__)

EVALUATION_SET_SIZE = 30
TRAIN_PRIORITY = 10
EVALUATE_PRIORITY = 20
DEFAULT_LEASE_S = 30.0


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


# --- enqueueing (called from the engine, inside the caller's transaction) ------------------


def _insert_job(session: Session, job: Job) -> Job:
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


def _merge_targets(job: Job, targets: list[dict[str, Any]]) -> list[dict[str, Any]]:
    have = {(t["condition"], t["n_demos"]) for t in job.payload.get("targets", [])}
    return [t for t in targets if (t["condition"], t["n_demos"]) not in have]


def enqueue_training(
    session: Session,
    *,
    study_id: int,
    participant_id: int,
    dataset_sha256: str,
    trajectory_ids: list[int],
    preset: str,
    seed: int,
    targets: list[dict[str, Any]],
) -> Job:
    key = f"train:{participant_id}:{dataset_sha256}"
    job = repo.job_by_key(session, key, lock=True)
    if job is None:
        job = _insert_job(
            session,
            Job(
                kind=JobKind.TRAIN_POLICY,
                dedupe_key=key,
                study_id=study_id,
                participant_id=participant_id,
                priority=TRAIN_PRIORITY,
                payload={
                    "participant_id": participant_id,
                    "dataset_sha256": dataset_sha256,
                    "trajectory_ids": trajectory_ids,
                    "preset": preset,
                    "seed": seed,
                    "targets": targets,
                },
            ),
        )
    missing = _merge_targets(job, targets)
    if not missing:
        return job
    if job.status == JobStatus.DONE:
        _policies_from_done_job(session, job, missing)
    else:
        job.payload = {**job.payload, "targets": [*job.payload["targets"], *missing]}
        if job.status == JobStatus.FAILED:
            job.status = JobStatus.QUEUED
            job.attempts = 0
    session.flush()
    return job


def _policies_from_done_job(session: Session, job: Job, targets: list[dict[str, Any]]) -> None:
    """Another condition asked for a dataset already trained: share the weights."""
    model = session.scalars(select(Policy).where(Policy.job_id == job.id).limit(1)).one()
    new = _create_policies(
        session,
        job,
        model.weights_path,
        model.weights_sha256,
        model.training_metrics,
        model.code_version,
        targets,
    )
    job.payload = {**job.payload, "targets": [*job.payload["targets"], *targets]}
    _after_policies(session, job, new)


def _create_policies(
    session: Session,
    job: Job,
    weights_path: str | None,
    weights_sha256: str,
    metrics: dict[str, Any],
    code_version: str,
    targets: list[dict[str, Any]],
) -> list[Policy]:
    payload = job.payload
    out = []
    for target in targets:
        existing = repo.policy_for(
            session, payload["participant_id"], target["condition"], target["n_demos"]
        )
        if existing is not None:
            continue
        policy = Policy(
            participant_id=payload["participant_id"],
            condition=target["condition"],
            iteration=target["iteration"],
            n_demos=target["n_demos"],
            dataset_sha256=payload["dataset_sha256"],
            trajectory_ids=payload["trajectory_ids"],
            preset=payload["preset"],
            weights_path=weights_path,
            weights_sha256=weights_sha256,
            training_metrics=metrics,
            code_version=code_version,
            job_id=job.id,
        )
        session.add(policy)
        out.append(policy)
    session.flush()
    return out


def _after_policies(session: Session, job: Job, policies: list[Policy]) -> None:
    wanted = {(t["condition"], t["n_demos"]) for t in job.payload["targets"] if t.get("evaluate")}
    to_evaluate = [p for p in policies if (p.condition, p.n_demos) in wanted]
    if to_evaluate:
        enqueue_evaluation(session, to_evaluate)


def enqueue_evaluation(session: Session, policies: list[Policy]) -> Job:
    """Evaluate policies (sharing weights) on the held-out set; one job per weights file."""
    first = policies[0]
    key = f"eval:{first.participant_id}:{first.weights_sha256}:held_out_30"
    job = repo.job_by_key(session, key, lock=True)
    ids = [p.id for p in policies]
    if job is None:
        return _insert_job(
            session,
            Job(
                kind=JobKind.EVALUATE_POLICY,
                dedupe_key=key,
                study_id=None,
                participant_id=first.participant_id,
                priority=EVALUATE_PRIORITY,
                payload={
                    "participant_id": first.participant_id,
                    "policy_ids": ids,
                    "weights_path": first.weights_path,
                    "preset": first.preset,
                    "evaluation_set": "held_out_30",
                },
            ),
        )
    missing = [i for i in ids if i not in job.payload["policy_ids"]]
    if missing:
        if job.status == JobStatus.DONE:
            _copy_evaluations(session, job, missing)
        job.payload = {**job.payload, "policy_ids": [*job.payload["policy_ids"], *missing]}
        session.flush()
    return job


def _copy_evaluations(session: Session, job: Job, policy_ids: list[int]) -> None:
    source = job.payload["policy_ids"][0]
    rows = session.scalars(select(Evaluation).where(Evaluation.policy_id == source)).all()
    for pid in policy_ids:
        for row in rows:
            session.add(
                Evaluation(
                    policy_id=pid,
                    evaluation_set=row.evaluation_set,
                    state_index=row.state_index,
                    success=row.success,
                    steps=row.steps,
                    job_id=job.id,
                )
            )
    session.flush()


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
                    Job.status == JobStatus.QUEUED,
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


def fail(session: Session, claim: ClaimedJob, error: str) -> bool:
    """Requeue the job (or fail it for good after max_attempts). False if the lease was lost."""
    job = session.get(Job, claim.id)
    if job is None or job.lease_owner != claim.worker_id or job.attempts != claim.attempt:
        return False
    retry = job.attempts < job.max_attempts
    job.status = JobStatus.QUEUED if retry else JobStatus.FAILED
    job.error = error[-4000:]
    job.lease_owner = None
    job.lease_expires_at = None
    if not retry:
        job.finished_at = utcnow()
    session.flush()
    return True


def retry_job(session: Session, job_id: int, *, actor: str, reason: str) -> Job:
    """An experimenter requeues a job that failed for good (audited; attempts start again)."""
    from lfd_study.study.engine import audit
    from lfd_study.study.errors import Conflict, NotFound

    job = session.get(Job, job_id)
    if job is None:
        raise NotFound(f"job {job_id} does not exist")
    if job.status != JobStatus.FAILED:
        raise Conflict(f"job {job_id} is {job.status.value}, not failed")
    job.status = JobStatus.QUEUED
    job.attempts = 0
    job.finished_at = None
    audit(
        session,
        actor,
        "job.retry",
        study_id=job.study_id,
        participant_id=job.participant_id,
        job_id=job_id,
        reason=reason,
        previous_error=(job.error or "")[-500:],
    )
    session.flush()
    return job


def job_progress(session: Session, job_id: int) -> dict[str, Any] | None:
    job = session.get(Job, job_id)
    return (
        None
        if job is None
        else {"status": job.status.value, "attempts": job.attempts, "progress": job.progress}
    )


# --- the work itself ----------------------------------------------------------------------


def load_demos(session: Session, trajectory_ids: list[int]) -> list[DemoTrajectory]:
    """Training pairs: executed controls of HC demos, latest labels of RC rollouts."""
    demos = []
    for tid in trajectory_ids:
        traj = session.get(Trajectory, tid)
        if traj is None:
            raise RuntimeError(f"trajectory {tid} of a training set does not exist")
        steps = repo.trajectory_steps(session, tid)
        if traj.kind == TrajectoryKind.RC_ROLLOUT:
            labels = repo.latest_labels(session, tid)
            pairs = [
                (s.state, (labels[s.t].rotation, labels[s.t].extension))
                for s in steps
                if s.t in labels
            ]
        else:
            pairs = [(s.state, (s.control_rotation, s.control_extension)) for s in steps]
        demos.append(
            DemoTrajectory(tid, traj.kind.value, [p[0] for p in pairs], [p[1] for p in pairs])
        )
    return demos


def _study_of(session: Session, participant_id: int) -> Study:
    participant = repo.get_participant(session, participant_id)
    assert participant is not None
    study = repo.get_study(session, participant.study_id)
    assert study is not None
    return study


def _settings_for(session: Session, participant_id: int) -> Settings:
    from lfd_study.study.engine import study_protocol

    return study_protocol(_study_of(session, participant_id)).settings


def write_atomically(
    directory: Path, suffix: str, writer: Callable[[Path], None]
) -> tuple[Path, str]:
    """Write via `writer` to a temp file, fsync, rename to ``<sha256><suffix>``; fsync the dir.

    The returned path is absolute: rows outlive the working directory of the worker.
    """
    directory = directory.resolve()
    directory.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=suffix)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        writer(tmp)
        digest = hashlib.sha256()
        with open(tmp, "rb+") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                digest.update(chunk)
            fh.flush()
            os.fsync(fh.fileno())
        sha = digest.hexdigest()
        final = directory / f"{sha}{suffix}"
        os.replace(tmp, final)
        dir_fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
        return final, sha
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


@dataclass
class WorkerContext:
    factory: sessionmaker[Session]
    backend: LearningBackend
    policy_dir: Path
    lease_s: float = DEFAULT_LEASE_S


class _Heartbeat:
    """Extends the lease in the background and carries the latest progress to the job row."""

    def __init__(self, ctx: WorkerContext, claim: ClaimedJob) -> None:
        self.ctx, self.claim = ctx, claim
        self.progress: dict[str, Any] | None = None
        self.lost = threading.Event()
        self._stop = threading.Event()
        self._dirty = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"heartbeat-{claim.id}", daemon=True)

    def __enter__(self) -> _Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._dirty.set()
        self._thread.join()

    def report(self, progress: dict[str, Any]) -> None:
        self.progress = progress
        self._dirty.set()

    def _run(self) -> None:
        interval = max(0.2, self.ctx.lease_s / 3)
        last = 0.0
        while not self._stop.is_set():
            self._dirty.wait(timeout=interval)
            if self._stop.is_set():
                break
            # Progress at most twice a second; the lease at least every `interval`.
            if self._dirty.is_set() and time.monotonic() - last < 0.5:
                time.sleep(0.5 - (time.monotonic() - last))
            self._dirty.clear()
            try:
                with unit_of_work(self.ctx.factory) as session:
                    ok = heartbeat(
                        session, self.claim, lease_s=self.ctx.lease_s, progress=self.progress
                    )
                last = time.monotonic()
                if not ok:
                    self.lost.set()
                    return
            except Exception:  # a transient database error: try again next beat
                log.exception("job %s: heartbeat failed", self.claim.id)


def run_train_job(ctx: WorkerContext, claim: ClaimedJob, beat: _Heartbeat) -> None:
    payload = claim.payload
    with unit_of_work(ctx.factory) as session:
        demos = load_demos(session, payload["trajectory_ids"])
        settings = _settings_for(session, payload["participant_id"])

    def progress(p: TrainProgress) -> None:
        if beat.lost.is_set():
            raise LeaseLostError(f"job {claim.id}: lease lost during training")
        beat.report(
            {
                "epoch": p.epoch,
                "max_epochs": p.max_epochs,
                "train_loss": p.train_loss,
                "validation_loss": p.validation_loss,
            }
        )

    started = time.perf_counter()
    outcome = ctx.backend.train(
        demos, preset=payload["preset"], seed=payload["seed"], settings=settings, progress=progress
    )
    seconds = time.perf_counter() - started
    path, sha = write_atomically(
        ctx.policy_dir, ".policy", lambda p: ctx.backend.save(outcome.model, p)
    )
    metrics = {**outcome.metrics, "train_seconds": round(seconds, 3), "backend": ctx.backend.name}
    with unit_of_work(ctx.factory) as session:
        complete(
            session, claim, {"weights_path": str(path), "weights_sha256": sha, "metrics": metrics}
        )
        job = session.get(Job, claim.id)
        assert job is not None
        # Targets may have been added while we trained; read them from the row now.
        policies = _create_policies(
            session, job, str(path), sha, metrics, ctx.backend.code_version, job.payload["targets"]
        )
        _after_policies(session, job, policies)


def run_evaluate_job(ctx: WorkerContext, claim: ClaimedJob, beat: _Heartbeat) -> None:
    from lfd_study.study.engine import on_evaluations_recorded
    from lfd_study.study.world import held_out_state_jsons, require_state_set, world_config

    payload = claim.payload
    with unit_of_work(ctx.factory) as session:
        settings = _settings_for(session, payload["participant_id"])
        study = _study_of(session, payload["participant_id"])
        require_state_set(study.id, study.state_set_version)
    beat.report({"stage": "evaluating", "states": EVALUATION_SET_SIZE})
    states = held_out_state_jsons(world_config(settings))
    results = ctx.backend.evaluate(
        Path(payload["weights_path"]), preset=payload["preset"], states=states, settings=settings
    )
    if len(results) != len(states):
        raise RuntimeError(f"evaluation returned {len(results)} results for {len(states)} states")
    with unit_of_work(ctx.factory) as session:
        complete(
            session, claim, {"successes": sum(r.success for r in results), "states": len(results)}
        )
        job = session.get(Job, claim.id)
        assert job is not None
        for policy_id in job.payload["policy_ids"]:
            if repo.evaluation_count(session, policy_id):
                continue
            session.add_all(
                Evaluation(
                    policy_id=policy_id,
                    evaluation_set=payload["evaluation_set"],
                    state_index=i,
                    success=r.success,
                    steps=r.steps,
                    job_id=claim.id,
                )
                for i, r in enumerate(results)
            )
        session.flush()
        on_evaluations_recorded(session, payload["participant_id"])


HANDLERS: dict[JobKind, Callable[[WorkerContext, ClaimedJob, _Heartbeat], None]] = {
    JobKind.TRAIN_POLICY: run_train_job,
    JobKind.EVALUATE_POLICY: run_evaluate_job,
}


def default_worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{threading.get_ident()}"


def run_one(ctx: WorkerContext, worker_id: str | None = None) -> int | None:
    """Claim and run one job; returns its id, or None when the queue is empty."""
    worker_id = worker_id or default_worker_id()
    with unit_of_work(ctx.factory) as session:
        claim = claim_next(session, worker_id, lease_s=ctx.lease_s)
    if claim is None:
        return None
    log.info(
        "job %s (%s) attempt %s claimed by %s", claim.id, claim.kind.value, claim.attempt, worker_id
    )
    try:
        with _Heartbeat(ctx, claim) as beat:
            HANDLERS[claim.kind](ctx, claim, beat)
    except LeaseLostError:
        log.warning("job %s: lease lost; leaving it to its new owner", claim.id)
    except Exception:
        error = traceback.format_exc()
        log.error("job %s failed:\n%s", claim.id, error)
        with unit_of_work(ctx.factory) as session:
            fail(session, claim, error)
    return claim.id


def run_worker(
    ctx: WorkerContext,
    *,
    stop: threading.Event | None = None,
    poll_s: float = 1.0,
    exit_when_idle: bool = False,
    worker_id: str | None = None,
) -> int:
    """Run jobs until `stop` is set (or the queue is empty with `exit_when_idle`)."""
    done = 0
    stop = stop or threading.Event()
    while not stop.is_set():
        job_id = run_one(ctx, worker_id)
        if job_id is None:
            if exit_when_idle:
                break
            stop.wait(poll_s)
        else:
            done += 1
    return done


@contextlib.contextmanager
def background_worker(ctx: WorkerContext, poll_s: float = 0.2) -> Iterator[threading.Event]:
    """A worker thread for the lifetime of the block (the server's default worker)."""
    stop = threading.Event()
    thread = threading.Thread(
        target=run_worker, args=(ctx,), kwargs={"stop": stop, "poll_s": poll_s}, daemon=True
    )
    thread.start()
    try:
        yield stop
    finally:
        stop.set()
        thread.join()
