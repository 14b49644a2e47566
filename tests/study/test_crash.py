"""SIGKILL in the middle of recording and of training: nothing acknowledged is lost,
nothing is duplicated, nothing half-done is reported done."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker
from tests.conftest import REPO_ROOT
from tests.study.helpers import make_study, simulation, synthetic, walk_to

from lfd_study.db import unit_of_work
from lfd_study.db.models import (
    Job,
    JobKind,
    JobStatus,
    Policy,
    PolicyWeights,
    Step,
    Trajectory,
    TrajectoryStatus,
)
from lfd_study.study.errors import Conflict
from lfd_study.study.kernel.steps import StepIn, record_steps
from lfd_study.study.tasks import TeleopTask, get_current_task
from lfd_study.study.teleop import recover_interrupted, start_trajectory
from lfd_study.study.training.backends import FeatureRidgeBackend
from lfd_study.study.training.queue import (
    ClaimedJob,
    LeaseLostError,
    claim_next,
    complete,
    heartbeat,
)
from lfd_study.study.worker import WorkerContext, run_one

#: The child finds `tests` at the repository root, and the same `lfd_study` as this process.
CHILD_ENV = {
    **os.environ,
    "PYTHONPATH": os.pathsep.join(p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH")) if p),
}


def _integrity_ok(factory: sessionmaker[Session]) -> None:
    with factory() as s:
        if s.get_bind().dialect.name == "sqlite":
            assert s.connection().exec_driver_sql("PRAGMA integrity_check").scalar() == "ok"
            assert s.connection().exec_driver_sql("PRAGMA foreign_key_check").all() == []


@pytest.mark.parametrize("round_", range(3))
def test_sigkill_while_recording_loses_no_acknowledged_step(
    factory: sessionmaker[Session], db_url: str, round_: int
) -> None:
    _, (e, _) = make_study(factory, protocol_file="tiny.yaml")
    task = walk_to(factory, synthetic(e), "hc_demos", "tiny.yaml")
    index = task.phase_index
    assert index is not None
    rng = random.Random(round_)
    child = subprocess.Popen(
        [sys.executable, str(Path(__file__).with_name("crash_child.py")), db_url,
         str(e.participant_id), str(index), str(rng.choice([0.0, 0.005, 0.02]))],
        stdout=subprocess.PIPE, text=True, env=CHILD_ENV, cwd=REPO_ROOT,
    )  # fmt: skip
    assert child.stdout is not None
    first = child.stdout.readline().split()
    assert first[0] == "TRAJECTORY", first
    tid = int(first[1])
    acked: list[int] = []
    kill_after = rng.randint(2, 12)
    while len(acked) < kill_after:
        line = child.stdout.readline()
        assert line.startswith("ACK"), line
        acked.append(int(line.split()[1]))
    time.sleep(rng.random() * 0.01)  # land anywhere: between batches or inside a commit
    child.send_signal(signal.SIGKILL)
    child.wait()
    acked += [
        int(line.split()[1]) for line in child.stdout.read().splitlines() if line.startswith("ACK")
    ]
    highest_acked = max(acked)

    # "Restart": the server's start-up recovery, then the participant comes back.
    with unit_of_work(factory) as s:
        assert recover_interrupted(s) == 1
    _integrity_ok(factory)
    with unit_of_work(factory) as s:
        ts = s.scalars(select(Step.t).where(Step.trajectory_id == tid).order_by(Step.t)).all()
        # every acknowledged step exactly once; at most one unacknowledged batch, complete
        assert list(ts) == list(range(len(ts)))
        assert highest_acked + 1 <= len(ts) <= highest_acked + 1 + 2
        assert len(ts) % 2 == 0  # batches of two are atomic: whole or absent
        traj = s.get(Trajectory, tid)
        assert traj is not None
        assert traj.status == TrajectoryStatus.INCOMPLETE
        assert not traj.kept
        current = get_current_task(s, e.participant_id)
        assert isinstance(current, TeleopTask)
        assert current.phase_index == index
        assert current.trajectory is None  # a fresh attempt of the same slot
        resumed = start_trajectory(s, e.participant_id, index)
    assert resumed.trajectory_id != tid
    assert (resumed.slot, resumed.attempt, resumed.next_t) == (traj.slot, traj.attempt + 1, 0)
    # The interrupted attempt's steps cannot be extended any more.
    with pytest.raises(Conflict), unit_of_work(factory) as s:
        record_steps(s, tid, [StepIn(t=len(ts), state={"x": 1}, control=(0, 0))])


def _queued_training(factory: sessionmaker[Session]) -> int:
    """A participant who just finished the two shared demos: θ_0 is queued."""
    _, (e, _) = make_study(factory, protocol_file="tiny.yaml")
    p = synthetic(e)
    sim = simulation(factory, "tiny.yaml")
    for _ in range(100):
        with unit_of_work(factory) as s:
            if s.scalar(select(func.count()).select_from(Job)):
                break
        assert sim.step(p)
    with unit_of_work(factory) as s:
        job = s.scalars(select(Job)).one()
        assert job.kind == JobKind.TRAIN_POLICY
        assert job.status == JobStatus.QUEUED
        return job.id


def test_sigkill_worker_mid_training_retries_and_never_reports_done(
    factory: sessionmaker[Session], db_url: str, policy_dir: Path
) -> None:
    job_id = _queued_training(factory)
    worker = subprocess.Popen(
        [sys.executable, "-m", "lfd_study.cli.main", "worker", "--db", db_url,
         "--backend", "tests.study.slow_backend:make", "--policy-dir", str(policy_dir),
         "--lease", "1.5"],
        env=CHILD_ENV, cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    epoch = -1
    while time.monotonic() < deadline:  # progress is readable while the job runs
        with unit_of_work(factory) as s:
            job = s.get(Job, job_id)
            assert job is not None
            epoch = (job.progress or {}).get("epoch", -1)
            if job.status == JobStatus.RUNNING and epoch >= 5:
                break
        time.sleep(0.05)
    assert epoch >= 5, "the worker never reported progress"
    worker.send_signal(signal.SIGKILL)
    worker.wait()
    with unit_of_work(factory) as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.status == JobStatus.RUNNING  # claimed by a dead worker: not done
        assert job.attempts == 1
        assert s.scalar(select(func.count()).select_from(Policy)) == 0
        dead_owner = job.lease_owner
    _integrity_ok(factory)
    assert not [p for p in policy_dir.iterdir() if not p.name.startswith(".tmp-")]

    ctx = WorkerContext(factory, FeatureRidgeBackend(), policy_dir, lease_s=5)
    with unit_of_work(factory) as s:  # the lease has not expired yet: nobody may take it
        assert claim_next(s, "early-bird") is None
    time.sleep(1.6)
    assert run_one(ctx, "rescuer") == job_id
    with unit_of_work(factory) as s:
        job = s.get(Job, job_id)
        assert job is not None
        assert job.status == JobStatus.DONE
        assert job.attempts == 2
        policies = s.scalars(select(Policy).where(Policy.job_id == job_id)).all()
        assert sorted((p.condition, p.n_demos) for p in policies) == [("hc", 2), ("rc", 2)]
        assert len({p.weights_sha256 for p in policies}) == 1
        stored = s.get(PolicyWeights, policies[0].weights_sha256)
        assert stored is not None
        assert stored.size_bytes == len(stored.data) > 0
    # The dead worker's claim can never report the job done.
    stale = ClaimedJob(job_id, JobKind.TRAIN_POLICY, {}, 1, dead_owner or "", None)
    with pytest.raises(LeaseLostError), unit_of_work(factory) as s:
        complete(s, stale, {"forged": True})
    with unit_of_work(factory) as s:
        assert not heartbeat(s, stale)
        assert s.get(Job, job_id).result.get("forged") is None  # type: ignore[union-attr]
