"""The dashboard in a real headless Chromium against a real uvicorn server.

An experimenter logs in, creates a study from `laskey2017_singulation.yaml`, enrols two
participants; synthetic participants (the store's simulate machinery, on the same
database) then take part while the page's progress table updates by itself; the
experimenter watches a participant live, replays a trajectory, opens the analysis and
downloads the CSV export, and the audit log records it.
"""

from __future__ import annotations

import threading
import time
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from argon2 import PasswordHasher
from playwright.sync_api import Browser, expect
from sqlalchemy.orm import Session, sessionmaker
from tests.study.helpers import protocol_path

from api.live import FRONTEND_DIST, free_port, start_uvicorn, stop_uvicorn
from browser.axe import assert_accessible
from browser.waiting import csp_violations, wait_for_js
from lfd_study.api.admin import auth
from lfd_study.api.app import create_app
from lfd_study.api.settings import ApiSettings
from lfd_study.db import make_engine, make_session_factory, unit_of_work
from lfd_study.db.models import AuditEvent, Participant, ParticipantStatus, Step
from lfd_study.sim.state import SceneState
from lfd_study.study import repository as study_repo
from lfd_study.study.consent import give_consent
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.kernel.context import get_study
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.kernel.steps import StepIn, record_steps
from lfd_study.study.protocol import load_protocol
from lfd_study.study.robots import SimRuntime
from lfd_study.study.simulate import Simulation, SyntheticParticipant
from lfd_study.study.teleop import start_trajectory
from lfd_study.study.training.registry import load_backend
from lfd_study.study.training.weights import LocalWeights
from lfd_study.supervisors.participants import ParticipantParams

pytestmark = pytest.mark.browser

PASSWORD = "correct horse battery staple"
#: Tasks each synthetic participant does (~0.4 s each here): consent to the first HC demos.
TASKS_PER_PARTICIPANT = 22


@dataclass
class Server:
    base_url: str
    factory: sessionmaker[Session]


@pytest.fixture
def server(sqlite_url: str, monkeypatch: pytest.MonkeyPatch) -> Iterator[Server]:
    if not (FRONTEND_DIST / "admin.html").is_file():
        pytest.skip("frontend not built (make frontend)")
    monkeypatch.setattr(auth, "_hasher", PasswordHasher(time_cost=1, memory_cost=1024))
    db = make_engine(sqlite_url)
    factory = make_session_factory(db)
    with unit_of_work(factory) as s:
        auth.create_account(s, "alice", PASSWORD)
    port = free_port()
    app = create_app(ApiSettings(database_url=sqlite_url, frontend_dist=FRONTEND_DIST))
    running = start_uvicorn(app, port)
    try:
        yield Server(f"http://127.0.0.1:{port}", factory)
    finally:
        stop_uvicorn(*running)
        db.dispose()


def _drive(factory: sessionmaker[Session], study_id: int, stop: threading.Event) -> None:
    """Two synthetic participants, round-robin, a fixed number of tasks each."""
    with unit_of_work(factory) as s:
        study = get_study(s, study_id)
        settings = study_protocol(study).settings
        people = [
            (p.id, p.code, study_repo.current_order(s, p.id))
            for p in s.query(Participant).filter_by(study_id=study_id).order_by(Participant.id)
        ]
    sim = Simulation(
        factory, SimRuntime(load_backend("feature_ridge"), LocalWeights(factory)), settings
    )
    synthetic = []
    for i, (pid, code, order) in enumerate(people):
        rng = np.random.default_rng(i)
        blocks = [str(b) for b in order.block_order] if order else []
        synthetic.append(
            SyntheticParticipant(pid, code, blocks, ParticipantParams().draw(rng), rng)
        )
    for _ in range(TASKS_PER_PARTICIPANT):
        for p in synthetic:
            if stop.is_set():
                return
            sim.step(p)


def _demos(text: str) -> int:
    return int(text.split("HC")[1].split("·")[0])


def test_experimenter_runs_a_study_from_the_dashboard(
    server: Server, browser: Browser, tmp_path: Path
) -> None:
    stop = threading.Event()
    driver: threading.Thread | None = None
    context = browser.new_context(accept_downloads=True, viewport={"width": 1366, "height": 900})
    try:
        page = context.new_page()
        refused = csp_violations(page)
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))

        # Log in (a wrong password first: the error is shown in place).
        page.goto(f"{server.base_url}/admin")
        page.fill("#login-username", "alice")
        page.fill("#login-password", "not the password")
        page.click("button[type=submit]")
        expect(page.get_by_test_id("login-error")).to_contain_text("wrong username or password")
        page.fill("#login-password", PASSWORD)
        page.click("button[type=submit]")
        expect(page.get_by_test_id("username")).to_have_text("alice")

        # An invalid upload: its problems are listed with file and field.
        bad = tmp_path / "broken.yaml"
        bad.write_text("name: broken\nversion: '1'\ntitle: t\nsettings: {horizon: 0}\nphases: []\n")
        page.set_input_files("#protocol-upload", str(bad))
        page.click("#create-from-upload")
        problems = page.get_by_test_id("protocol-errors")
        expect(problems).to_contain_text("broken.yaml")
        expect(problems).to_contain_text("settings.horizon")

        # Create the paper's study from the shipped protocol.
        page.select_option("#protocol-file", "laskey2017_singulation.yaml")
        page.click("#create-from-library")
        expect(page.get_by_test_id("study-title")).to_contain_text("singulate")
        study_id = int(page.url.split("#/study/")[1].split("/")[0])

        # Enrol two: links and QR codes to print.
        page.click("[data-tab=enrol]")
        page.fill("#enrol-n", "2")
        page.click("#enrol-button")
        tickets = page.get_by_test_id("ticket")
        expect(tickets).to_have_count(2)
        links = [t.inner_text() for t in page.get_by_test_id("link").all()]
        assert all("/p/" in link for link in links)
        assert page.locator("img.qr").count() == 2
        # The header's count follows the enrolment (it said "0 participants").
        expect(page.get_by_test_id("participant-count")).to_have_text("2 participants")
        assert_accessible(page, "dashboard: enrolment")

        page.click("[data-tab=counterbalancing]")
        cb = page.get_by_test_id("counterbalancing")
        expect(cb).to_contain_text("hc_block → rc_block")
        expect(cb).to_contain_text("rc_block → hc_block")

        # Progress, then synthetic participants take part: the table follows by itself.
        page.click("[data-tab=progress]")
        expect(page.get_by_test_id("progress")).to_contain_text("P002")
        expect(page.get_by_test_id("progress")).to_contain_text("consent")
        driver = threading.Thread(target=_drive, args=(server.factory, study_id, stop))
        driver.start()
        p1 = page.get_by_test_id("demos-P001")
        expect(p1).not_to_have_text("HC 0 · RC 0", timeout=60_000)
        first = _demos(p1.inner_text())
        deadline = time.monotonic() + 60
        while _demos(p1.inner_text()) <= first and driver.is_alive():
            assert time.monotonic() < deadline, "progress did not update"
            time.sleep(0.3)
        expect(page.get_by_test_id("progress")).to_contain_text("initial_hc")

        # A participant's page: the live view follows their committed steps.
        page.click("text=P001")
        expect(page.get_by_test_id("live-info")).to_contain_text("trajectory", timeout=20_000)
        expect(page.get_by_test_id("trajectories")).to_contain_text("hc_demo")
        demo_row = page.get_by_test_id("trajectories").locator("tr", has_text="hc_demo").first
        demo_row.locator("[data-replay]").click()
        expect(page.get_by_test_id("replay-info")).to_contain_text("t = 0")
        page.get_by_test_id("replay").get_by_role("button", name="Play", exact=True).click()
        expect(page.get_by_test_id("replay-info")).not_to_contain_text("t = 0 ")
        # At 800×600 the player opens in view: its canvas, controls and legend all visible.
        page.set_viewport_size({"width": 800, "height": 600})
        demo_row.locator("[data-replay]").click()
        expect(page.get_by_test_id("replay-info")).to_contain_text("t = ")
        replay = page.get_by_test_id("replay")
        for part in (
            replay.locator("canvas"),
            replay.get_by_role("button", name="Play", exact=True),
            replay.locator("input[type=range]"),
            page.get_by_test_id("replay-legend"),
        ):
            box = part.bounding_box()
            assert box is not None
            assert box["y"] >= 0
            assert box["y"] + box["height"] <= 600, box
            assert box["x"] + box["width"] <= 800, box
        expect(page.get_by_test_id("replay-legend")).to_contain_text("retroactive label")
        page.set_viewport_size({"width": 1366, "height": 900})

        driver.join(timeout=120)
        assert not driver.is_alive()

        # The analysis, and the export download.
        page.goto(f"{server.base_url}/admin#/study/{study_id}/analysis")
        expect(page.get_by_test_id("analysis-participants")).to_contain_text("2 participants")
        expect(
            page.get_by_test_id("success-table").or_(page.get_by_test_id("no-success"))
        ).to_be_visible()
        figure = page.locator("img[data-figure=fig5_success_vs_demos]")
        expect(figure).to_be_visible()
        assert "success rate" in (figure.get_attribute("alt") or ""), "alt text says what it shows"
        assert_accessible(page, "dashboard: analysis")
        figure_loaded = "(img) => img.complete && img.naturalWidth > 0"
        wait_for_js(page, f"() => ({figure_loaded})(document.querySelector('img[data-figure]'))")

        page.click("[data-tab=exports]")
        with page.expect_download() as info:
            page.get_by_test_id("export-csv").click()
        saved = tmp_path / "export.zip"
        info.value.save_as(saved)
        with zipfile.ZipFile(saved) as zf:
            names = {Path(n).name for n in zf.namelist()}
        assert {"data_dictionary.csv", "trajectories.csv", "steps.csv"} <= names

        page.click("[data-tab=audit]")
        expect(page.get_by_test_id("audit").first).to_contain_text("export.csv")

        # The Server panel: this web process's own figures, as /metrics has them.
        page.get_by_role("link", name="Server").click()
        expect(page.get_by_test_id("server-figures")).to_contain_text("live sessions")
        expect(page.get_by_test_id("server-latency")).to_contain_text("Group commit")
        expect(page.get_by_test_id("server-latency")).to_contain_text("Database queue: starts")
        expect(page.get_by_test_id("server-jobs")).to_contain_text("queued")
        expect(page.get_by_text("Updated")).to_be_visible()
        assert_accessible(page, "dashboard: server")
        assert errors == []
        assert refused == []
    finally:
        stop.set()
        if driver is not None:
            driver.join(timeout=60)
        context.close()
    with server.factory() as s:
        actions = {a for (a,) in s.query(AuditEvent.action).filter_by(study_id=study_id)}
    assert {"study.create", "participant.enrol", "export.csv"} <= actions


def test_participant_page_pauses_resumes_withdraws_and_deletes(
    server: Server, browser: Browser
) -> None:
    """Every status control of a participant's page, as the experimenter uses them: each
    wants a reason first; withdrawal asks for confirmation, deletion for the typed code."""
    protocol, source = load_protocol(protocol_path("two_demos.yaml"))
    with unit_of_work(server.factory) as s:
        study = create_study(s, protocol, source)
        s.flush()
        [enrolled] = enrol(s, study.id, 1)
    pid, code = enrolled.participant_id, enrolled.code
    with unit_of_work(server.factory) as s:
        give_consent(s, pid, 0, "t2")
        info = start_trajectory(s, pid, 1)
        state = SceneState.from_json(info.initial_state).to_json()
        steps = [StepIn(t=t, state=state, control=(0.1, 0.2)) for t in range(3)]
        record_steps(s, info.trajectory_id, steps)

    def status() -> ParticipantStatus:
        with unit_of_work(server.factory) as s:
            return s.get_one(Participant, pid).status

    context = browser.new_context(viewport={"width": 1366, "height": 900})
    try:
        page = context.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{server.base_url}/admin#/participant/{pid}")
        page.fill("#login-username", "alice")
        page.fill("#login-password", PASSWORD)
        page.click("button[type=submit]")
        expect(page.get_by_role("heading", name=f"Participant {code}")).to_be_visible()
        expect(page.get_by_test_id("trajectories")).to_contain_text("hc_demo")

        pause = page.get_by_role("button", name="Pause", exact=True)
        pause.click()
        expect(page.get_by_role("status").first).to_have_text("Give a reason first.")
        assert status() == ParticipantStatus.ACTIVE
        page.fill("#status-reason", "asked for a break")
        pause.click()
        expect(page.get_by_role("button", name="Resume", exact=True)).to_be_visible()
        assert status() == ParticipantStatus.PAUSED

        page.fill("#status-reason", "back from the break")
        page.get_by_role("button", name="Resume", exact=True).click()
        expect(page.get_by_role("button", name="Pause", exact=True)).to_be_enabled()
        assert status() == ParticipantStatus.ACTIVE

        # Withdrawal asks first: dismissed, nothing changes; accepted, they are withdrawn.
        page.fill("#status-reason", "changed their mind")
        page.once("dialog", lambda d: d.dismiss())
        page.get_by_role("button", name="Withdraw", exact=True).click()
        expect(page.get_by_role("button", name="Withdraw", exact=True)).to_be_enabled()
        assert status() == ParticipantStatus.ACTIVE
        page.once("dialog", lambda d: d.accept())
        page.get_by_role("button", name="Withdraw", exact=True).click()
        expect(page.locator("#delete-confirm")).to_be_visible()
        assert status() == ParticipantStatus.WITHDRAWN

        # Deletion needs the typed code; a wrong one deletes nothing.
        delete = page.get_by_role("button", name="Delete their data")
        page.fill("#status-reason", "asked for deletion")
        page.fill("#delete-confirm", "P999")
        delete.click()
        expect(page.get_by_role("status").first).not_to_be_empty()
        with unit_of_work(server.factory) as s:
            assert s.query(Step).count() == 3
        page.fill("#delete-confirm", code)
        delete.click()
        expect(page.get_by_test_id("trajectories")).not_to_contain_text("hc_demo")
        with unit_of_work(server.factory) as s:
            assert s.query(Step).count() == 0
            assert s.get_one(Participant, pid).status == ParticipantStatus.WITHDRAWN
        assert errors == []
    finally:
        context.close()
