"""The job queue: deduplication, claiming, leases and fencing, retries, atomic weights."""

from __future__ import annotations

import datetime as dt
import threading
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import make_study, simulation, synthetic

from lfd_study.db import unit_of_work
from lfd_study.db.models import Job, JobKind, JobStatus, Policy, PolicyWeights
from lfd_study.sim.initial_states import HELD_OUT_SIZE
from lfd_study.study import repository as repo
from lfd_study.study.errors import InvalidInput, NotFound
from lfd_study.study.training.backends import FeatureRidgeBackend
from lfd_study.study.training.queue import (
    LeaseLostError,
    claim_next,
    complete,
    fail,
    heartbeat,
    job_progress,
    retry_job,
)
from lfd_study.study.training.requests import request_training
from lfd_study.study.worker import WorkerContext, run_one


def _two_demos(factory: sessionmaker[Session]) -> tuple[int, int]:
    """A tiny-protocol participant after the shared demos (θ_0 queued): (pid, job id)."""
    _, (e, _) = make_study(factory, protocol_file="tiny.yaml")
    p = synthetic(e)
    sim = simulation(factory, "tiny.yaml")
    for _ in range(100):
        with unit_of_work(factory) as s:
            job = s.scalars(select(Job)).one_or_none()
            if job is not None:
                return e.participant_id, job.id
        assert sim.step(p)
    raise AssertionError("no training job was queued")


def test_identical_datasets_share_one_job(factory: sessionmaker[Session]) -> None:
    pid, job_id = _two_demos(factory)
    with unit_of_work(factory) as s:
        job = s.get(Job, job_id)
        assert job is not None
        targets = sorted((t["condition"], t["n_demos"]) for t in job.payload["targets"])
        assert targets == [("hc", 2), ("rc", 2)]  # the shared demos train one policy
        again = request_training(s, pid, [("rc", 2), ("hc", 2)])
        assert [j.id for j in again] == [job_id]
        assert len(s.scalars(select(Job)).all()) == 1
        with pytest.raises(InvalidInput, match="demos"):
            request_training(s, pid, [("hc", 3)])  # not collected yet


def test_claim_heartbeat_complete_are_fenced(factory: sessionmaker[Session]) -> None:
    _, job_id = _two_demos(factory)
    with unit_of_work(factory) as s:
        claim = claim_next(s, "w1", lease_s=60)
    assert claim is not None
    assert claim.id == job_id
    assert claim.attempt == 1
    with unit_of_work(factory) as s:
        assert claim_next(s, "w2") is None  # leased
        assert heartbeat(s, claim, progress={"epoch": 3, "max_epochs": 10})
    with unit_of_work(factory) as s:
        assert job_progress(s, job_id) == {
            "status": "running",
            "attempts": 1,
            "progress": {"epoch": 3, "max_epochs": 10},
        }
        # expire the lease: another worker takes over with a new attempt number
        s.execute(
            update(Job)
            .where(Job.id == job_id)
            .values(lease_expires_at=dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1))
        )
    with unit_of_work(factory) as s:
        retry = claim_next(s, "w2", lease_s=60)
    assert retry is not None
    assert retry.attempt == 2
    with unit_of_work(factory) as s:
        assert not heartbeat(s, claim)  # w1 lost its lease
        assert not fail(s, claim, "late failure")
    with pytest.raises(LeaseLostError), unit_of_work(factory) as s:
        complete(s, claim, {})
    with unit_of_work(factory) as s:
        complete(s, retry, {"ok": True})
    with unit_of_work(factory) as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert (job.status, job.result) == (JobStatus.DONE, {"ok": True})


def test_failures_retry_then_give_up(factory: sessionmaker[Session]) -> None:
    """Retries wait out a doubling back-off (the protocol's `jobs.backoff_s`: 4 s in
    tiny.yaml) and stop at its `jobs.max_attempts`; then only an experimenter retries."""
    _, job_id = _two_demos(factory)
    for attempt in (1, 2, 3):
        with unit_of_work(factory) as s:
            claim = claim_next(s, "w")
            assert claim is not None
            assert claim.attempt == attempt
            before = dt.datetime.now(dt.UTC)
            assert fail(s, claim, f"boom {attempt}")
        with unit_of_work(factory) as s:
            job = s.get(Job, job_id)
            assert job is not None
            if attempt == 3:
                break
            assert job.max_attempts == 3
            assert job.not_before is not None
            wait = (job.not_before.replace(tzinfo=dt.UTC) - before).total_seconds()
            assert 4.0 * 2 ** (attempt - 1) - 1 < wait <= 4.0 * 2 ** (attempt - 1) + 1
            assert claim_next(s, "w") is None  # backing off
            job.not_before = before - dt.timedelta(seconds=1)
    with unit_of_work(factory) as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.status == JobStatus.FAILED
        assert "boom 3" in (job.error or "")
        assert claim_next(s, "w") is None
        with pytest.raises(NotFound):
            retry_job(s, job_id + 1000, actor="admin:a", reason="x")
    with unit_of_work(factory) as s:
        retry_job(s, job_id, actor="admin:a", reason="fixed the disk")
    with unit_of_work(factory) as s:
        claim = claim_next(s, "w")
        assert claim is not None
        assert claim.attempt == 1


def test_worker_trains_writes_weights_atomically_and_evaluates(
    factory: sessionmaker[Session], policy_dir: Path
) -> None:
    _pid, job_id = _two_demos(factory)
    ctx = WorkerContext(factory, FeatureRidgeBackend(), policy_dir, lease_s=5)
    assert run_one(ctx, "w") == job_id
    with unit_of_work(factory) as s:
        policies = s.scalars(select(Policy).order_by(Policy.condition)).all()
        assert [(p.condition, p.n_demos, p.iteration) for p in policies] == [
            ("hc", 2, 0),
            ("rc", 2, 0),
        ]
        sha = policies[0].weights_sha256
        assert policies[0].weights_path is None  # the weights are in the database
        stored = s.get(PolicyWeights, sha)
        assert stored is not None
        eval_job = s.scalars(select(Job).where(Job.kind == JobKind.EVALUATE_POLICY)).one()
        assert sorted(eval_job.payload["policy_ids"]) == sorted(p.id for p in policies)
    import hashlib

    assert hashlib.sha256(stored.data).hexdigest() == sha
    # The worker's cache copy is named by the hash; no temporary file is left.
    assert (policy_dir / f"{sha}.policy").read_bytes() == stored.data
    assert not list(policy_dir.glob(".tmp-*"))
    assert run_one(ctx, "w") == eval_job.id
    with unit_of_work(factory) as s:
        for p in policies:
            assert repo.evaluation_count(s, p.id) == HELD_OUT_SIZE
    assert run_one(ctx, "w") is None


def test_a_broken_backend_fails_the_job_without_results(
    factory: sessionmaker[Session], policy_dir: Path
) -> None:
    _, job_id = _two_demos(factory)

    class Broken(FeatureRidgeBackend):
        def train(self, *args: object, **kwargs: object) -> Any:  # type: ignore[override]
            raise RuntimeError("out of memory")

    ctx = WorkerContext(factory, Broken(), policy_dir, lease_s=5)
    assert run_one(ctx, "w") == job_id
    with unit_of_work(factory) as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.status == JobStatus.QUEUED  # retried later
        assert "out of memory" in (job.error or "")
        assert not s.scalars(select(Policy)).all()


def test_concurrent_claims_take_different_jobs(factory: sessionmaker[Session]) -> None:
    """Two workers claiming at once never get the same job (SKIP LOCKED / BEGIN IMMEDIATE)."""
    _two_demos(factory)
    with unit_of_work(factory) as s:
        for i in range(5):
            s.add(Job(kind=JobKind.EVALUATE_POLICY, dedupe_key=f"extra-{i}", payload={}))
    claims: list[int] = []
    lock = threading.Lock()

    def worker(name: str) -> None:
        while True:
            with unit_of_work(factory) as s:
                claim = claim_next(s, name)
            if claim is None:
                return
            with lock:
                claims.append(claim.id)

    threads = [threading.Thread(target=worker, args=(f"w{i}",)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(claims) == sorted(set(claims))
    assert len(claims) == 6
