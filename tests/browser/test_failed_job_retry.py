"""A training job that fails for good never strands its participant.

A synthetic participant takes part (the store's simulate machinery, on the server's
database) while the worker's learner is broken: the job is tried as often as the protocol
says (`jobs.max_attempts`, no back-off here) and fails for good; the participant's page
says that the experimenter has been told. The experimenter retries it once from the CLI
(`lfd-study jobs retry`) and once from the dashboard's Retry button in Chromium; each
time the job finishes and the participant's flow resumes, the page moving on by itself.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from argon2 import PasswordHasher
from playwright.sync_api import Browser, expect
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from typer.testing import CliRunner

from api.live import FRONTEND_DIST, free_port, start_uvicorn, stop_uvicorn
from browser.waiting import csp_violations
from lfd_study.api.admin import auth
from lfd_study.api.app import create_app
from lfd_study.api.settings import ApiSettings
from lfd_study.cli.main import app as cli
from lfd_study.db import make_engine, make_session_factory, unit_of_work
from lfd_study.db.models import Job, JobStatus, Study
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.protocol import load_protocol
from lfd_study.study.robots import SimRuntime
from lfd_study.study.simulate import Simulation, SyntheticParticipant
from lfd_study.study.training.backends import (
    DemoTrajectory,
    FeatureRidgeBackend,
    TrainOutcome,
    TrainProgress,
)
from lfd_study.study.training.weights import LocalWeights
from lfd_study.study.worker import WorkerContext, background_worker
from lfd_study.supervisors.participants import ParticipantParams

pytestmark = pytest.mark.browser

PROTOCOL = Path(__file__).resolve().parents[1] / "api" / "protocols" / "retry_tiny.yaml"
PASSWORD = "correct horse battery staple"


class BreakableLearner(FeatureRidgeBackend):
    """The ridge learner, failing while `broken` is set (a full disk, a lost GPU...)."""

    def __init__(self) -> None:
        super().__init__()
        self.broken = threading.Event()

    def train(
        self,
        demos: Sequence[DemoTrajectory],
        *,
        preset: str,
        seed: int,
        settings: Any,
        progress: Callable[[TrainProgress], None],
    ) -> TrainOutcome:
        if self.broken.is_set():
            raise OSError(28, "No space left on device")
        return super().train(demos, preset=preset, seed=seed, settings=settings, progress=progress)


def _until(predicate: Callable[[], bool], what: str, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def _failed(factory: sessionmaker[Session]) -> list[int]:
    with unit_of_work(factory) as s:
        return list(s.scalars(select(Job.id).where(Job.status == JobStatus.FAILED)))


def _settled_failed(factory: sessionmaker[Session]) -> bool:
    """Some job failed for good and none is queued or running any more."""
    with unit_of_work(factory) as s:
        statuses = set(s.scalars(select(Job.status)))
    return JobStatus.FAILED in statuses and not statuses & {JobStatus.QUEUED, JobStatus.RUNNING}


def _walk_until_waiting(sim: Simulation, p: SyntheticParticipant) -> None:
    """Do the participant's tasks until they must wait for training."""
    for _ in range(200):
        if not sim.step(p):
            return
        assert not p.done, "the participant finished without waiting for training"
    raise AssertionError("the participant never waited for training")


@pytest.fixture
def study(
    sqlite_url: str, policy_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> Iterator[tuple[str, sessionmaker[Session], str, SyntheticParticipant, BreakableLearner]]:
    assert (FRONTEND_DIST / "admin.html").is_file(), "build the frontend first"
    monkeypatch.setattr(auth, "_hasher", PasswordHasher(time_cost=1, memory_cost=1024))
    db = make_engine(sqlite_url)
    factory = make_session_factory(db)
    proto, source = load_protocol(PROTOCOL)
    with unit_of_work(factory) as s:
        auth.create_account(s, "alice", PASSWORD)
        created = create_study(s, proto, source, name="retry")
        s.flush()
        (e,) = enrol(s, created.id, 1)
    rng = np.random.default_rng(0)
    person = SyntheticParticipant(
        e.participant_id, e.code, e.block_order, ParticipantParams().draw(rng), rng
    )
    port = free_port()
    settings = ApiSettings(
        database_url=sqlite_url,
        learning_backend="feature_ridge",
        policy_dir=policy_dir / "web",
        frontend_dist=FRONTEND_DIST,
    )
    running = start_uvicorn(create_app(settings), port)
    learner = BreakableLearner()
    learner.broken.set()
    ctx = WorkerContext(factory, learner, policy_dir / "worker", lease_s=5)
    try:
        with background_worker(ctx, poll_s=0.05):
            yield f"http://127.0.0.1:{port}", factory, e.token, person, learner
    finally:
        stop_uvicorn(*running)
        db.dispose()


def test_a_job_failed_for_good_is_retried_from_the_cli_and_the_dashboard(
    study: tuple[str, sessionmaker[Session], str, SyntheticParticipant, BreakableLearner],
    sqlite_url: str,
    browser: Browser,
) -> None:
    base_url, factory, token, person, learner = study
    proto, _ = load_protocol(PROTOCOL)
    sim = Simulation(
        factory, SimRuntime(FeatureRidgeBackend(), LocalWeights(factory)), proto.settings
    )
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    try:
        participant = context.new_page()
        refused = csp_violations(participant)
        participant.goto(f"{base_url}/p/{token}")

        # θ_0 fails on every attempt the protocol allows, then for good.
        _walk_until_waiting(sim, person)
        _until(lambda: _settled_failed(factory), "the first job to fail for good")
        failed = _failed(factory)
        with unit_of_work(factory) as s:
            for job_id in failed:
                job = s.get(Job, job_id)
                assert job is not None
                assert (job.attempts, job.max_attempts) == (2, 2)
                assert "No space left on device" in (job.error or "")
        participant.reload()
        notice = participant.locator("#waiting-reason")
        expect(notice).to_contain_text("The experimenter has been told")
        expect(notice).to_have_attribute("role", "alert")

        # From a terminal: refused for a job that has not failed, then queued again.
        runner = CliRunner()
        learner.broken.clear()
        listed = runner.invoke(cli, ["jobs", "list", "--failed", "--db", sqlite_url])
        assert [int(line.split()[0]) for line in listed.output.splitlines()] == failed[::-1]
        for job_id in failed:
            result = runner.invoke(
                cli, ["jobs", "retry", str(job_id), "--reason", "freed disk", "--db", sqlite_url]
            )
            assert result.exit_code == 0, result.output
            assert f"job {job_id}" in result.output
        again = runner.invoke(
            cli, ["jobs", "retry", str(failed[0]), "--reason", "x", "--db", sqlite_url]
        )
        assert again.exit_code == 1
        assert "not failed" in again.output
        # The flow resumes: the page leaves "please wait" by itself, the participant goes on.
        expect(participant.locator("#waiting-reason")).to_have_count(0, timeout=30_000)
        participant.goto("about:blank")  # the synthetic participant does the next tasks
        _until(lambda: sim.step(person), "the participant to go on after the CLI retry")

        # Broken again: the next training the participant waits for fails for good.
        learner.broken.set()
        _walk_until_waiting(sim, person)
        _until(lambda: _settled_failed(factory), "the next jobs to fail for good")
        participant.goto(f"{base_url}/p/{token}")
        expect(participant.locator("#waiting-reason")).to_contain_text(
            "The experimenter has been told"
        )

        # The experimenter sees it on the study's progress and retries from the dashboard.
        admin = context.new_page()
        admin.goto(f"{base_url}/admin")
        admin.fill("#login-username", "alice")
        admin.fill("#login-password", PASSWORD)
        admin.click("button[type=submit]")
        expect(admin.get_by_test_id("username")).to_have_text("alice")
        expect(admin.get_by_role("heading", name="Studies")).to_be_visible()
        with unit_of_work(factory) as s:
            (study_id,) = s.scalars(select(Study.id))
        admin.goto(f"{base_url}/admin#/study/{study_id}/progress")
        panel = admin.get_by_test_id("failed-jobs")
        expect(panel).to_contain_text("failed after 2 of 2 attempts", timeout=30_000)
        expect(panel).to_contain_text("No space left on device")
        learner.broken.clear()
        admin.locator("[data-retry]").first.click()
        expect(panel).to_contain_text("Give a reason first.")
        admin.fill("#retry-reason", "freed disk again")
        for job_id in _failed(factory):
            admin.locator(f"[data-retry='{job_id}']").click()
            expect(panel).to_contain_text(f"job #{job_id} queued again")
        expect(panel.get_by_role("alert")).to_have_count(0, timeout=30_000)

        # The participant's page moves on by itself; they finish the study.
        expect(participant.locator("#waiting-reason")).to_have_count(0, timeout=30_000)
        for _ in range(200):
            if person.done:
                break
            sim.step(person) or time.sleep(0.05)
        assert person.done
        with unit_of_work(factory) as s:
            retries = s.scalars(select(Job).where(Job.status != JobStatus.DONE)).all()
            assert not retries, [(j.id, j.status) for j in retries]
        assert not refused
    finally:
        context.close()
