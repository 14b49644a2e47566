"""The worker: claims jobs from the queue and runs them with a learning backend.

It sits above every feature: a finished evaluation may complete a participant's
train_evaluate phase (:func:`lfd_study.study.progress.on_evaluations_recorded`). Workers
run in the server (a background thread) or as ``lfd-study worker`` processes; training
and evaluation run outside any transaction, their results are written with the fenced
completion of the job (:mod:`lfd_study.study.training.queue`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import (
    Driver,
    Evaluation,
    Job,
    JobKind,
    Policy,
    Study,
    Trajectory,
    TrajectoryKind,
)
from lfd_study.sim.initial_states import HELD_OUT_SIZE
from lfd_study.study import repository as repo
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.progress import on_evaluations_recorded
from lfd_study.study.protocol_settings import Settings
from lfd_study.study.sim_setup import held_out_state_jsons, require_state_set, world_config
from lfd_study.study.training.backends import DemoTrajectory, LearningBackend, TrainProgress
from lfd_study.study.training.jobs import after_policies, create_policies
from lfd_study.study.training.queue import (
    DEFAULT_LEASE_S,
    ClaimedJob,
    LeaseLostError,
    claim_next,
    complete,
    fail,
    heartbeat,
)
from lfd_study.study.training.weights import LocalWeights, remove_temp_files

log = logging.getLogger(__name__)


def load_demos(session: Session, trajectory_ids: list[int]) -> list[DemoTrajectory]:
    """Training pairs: executed controls of HC demos, latest labels of RC rollouts, and
    of HG rollouts the steps the participant drove (HG-DAgger: the robot's own steps carry
    no label)."""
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
        elif traj.kind == TrajectoryKind.HG_ROLLOUT:
            pairs = [
                (s.state, (s.control_rotation, s.control_extension))
                for s in steps
                if s.driver == Driver.HUMAN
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
    return study_protocol(_study_of(session, participant_id)).settings


@dataclass
class WorkerContext:
    """What a worker runs with. `policy_dir` is this host's weights cache (its own disk:
    the weights themselves travel through the database, :mod:`.training.weights`)."""

    factory: sessionmaker[Session]
    backend: LearningBackend
    policy_dir: Path
    lease_s: float = DEFAULT_LEASE_S

    def __post_init__(self) -> None:
        self.weights = LocalWeights(self.factory, self.policy_dir)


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
    _, data, sha = ctx.weights.save(lambda p: ctx.backend.save(outcome.model, p))
    metrics = {**outcome.metrics, "train_seconds": round(seconds, 3), "backend": ctx.backend.name}
    with unit_of_work(ctx.factory) as session:
        complete(session, claim, {"weights_sha256": sha, "metrics": metrics})
        # In the completing transaction: no policy row ever names weights not stored.
        ctx.weights.store.put(session, data)
        job = session.get(Job, claim.id)
        assert job is not None
        # Targets may have been added while we trained; read them from the row now.
        policies = create_policies(
            session, job, sha, metrics, ctx.backend.code_version, job.payload["targets"]
        )
        after_policies(session, job, policies)


def run_evaluate_job(ctx: WorkerContext, claim: ClaimedJob, beat: _Heartbeat) -> None:
    payload = claim.payload
    with unit_of_work(ctx.factory) as session:
        settings = _settings_for(session, payload["participant_id"])
        study = _study_of(session, payload["participant_id"])
        require_state_set(study.id, study.state_set_version)
        sha = payload.get("weights_sha256")
        if sha is None:  # a job queued before weights were content-addressed (0400)
            first = session.get(Policy, payload["policy_ids"][0])
            assert first is not None
            sha = first.weights_sha256
    beat.report({"stage": "evaluating", "states": HELD_OUT_SIZE})
    weights = ctx.weights.path(sha, payload.get("weights_path"))
    states = held_out_state_jsons(world_config(settings))
    results = ctx.backend.evaluate(
        weights, preset=payload["preset"], states=states, settings=settings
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
    """Run jobs until `stop` is set (or the queue is empty with `exit_when_idle`).

    Starts by removing the temporary files a killed worker left in its weights cache.
    """
    remove_temp_files(ctx.policy_dir)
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
