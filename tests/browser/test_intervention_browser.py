"""The intervention page in real Chromium: the robot drives; the participant takes over
with the space bar and with an injected gamepad's trigger, hands back by releasing, reloads
mid-rollout and resumes; the store says who drove each step, the participant's steps carry
their commands, and every step carries its timing."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, Page
from sqlalchemy import select

from api.bots import to_intervention
from api.live import REPO_ROOT, LiveServer, live_server
from browser.axe import assert_accessible
from browser.conftest import DIST
from browser.test_participant_browser import FAKE_GAMEPAD
from browser.waiting import wait_for_js
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Driver, Step, Trajectory, TrajectoryKind, TrajectoryStatus

pytestmark = pytest.mark.browser

PROTOCOL = REPO_ROOT / "tests" / "study" / "protocols" / "tiny_three_arm.yaml"
TIMED = ("client_time", "client_frame_t", "server_received_at", "server_step_ms",
         "server_sent_at", "frame_displayed_ms")  # fmt: skip


@pytest.fixture
def hg_server(sqlite_url: str, policy_dir: Path) -> Iterator[LiveServer]:
    assert (DIST / "index.html").is_file(), "build the frontend first: cd frontend && npm run build"
    with live_server(sqlite_url, policy_dir, participants=3, protocol=PROTOCOL) as live:
        yield live


def _complete(server: LiveServer, trajectory: int) -> bool:
    with unit_of_work(server.factory) as s:
        traj = s.get(Trajectory, trajectory)
        return traj is not None and traj.status == TrajectoryStatus.COMPLETE


def _data(page: Page, key: str) -> str:
    return str(page.evaluate(f"() => document.querySelector('#app').dataset.{key} || ''"))


def _wait_driver(page: Page, who: str) -> int:
    wait_for_js(page, f"() => document.querySelector('#app').dataset.driver === '{who}'")
    assert page.locator("#driver").inner_text() == (
        "You are driving" if who == "human" else "The robot is driving"
    )
    return int(_data(page, "step") or 0)


def _wait_steps(page: Page, after: int, n: int = 2) -> int:
    wait_for_js(page, f"() => Number(document.querySelector('#app').dataset.step) >= {after + n}")
    return int(_data(page, "step"))


def test_take_over_by_keyboard_and_gamepad_hand_back_and_reload(
    browser: Browser, hg_server: LiveServer
) -> None:
    to_intervention(hg_server, PROTOCOL)
    context = browser.new_context(viewport={"width": 1024, "height": 700})
    context.add_init_script(FAKE_GAMEPAD)
    page = context.new_page()
    page.goto(f"{hg_server.base_url}/p/{hg_server.tokens[2]}")
    wait_for_js(page, "() => document.querySelector('#app').dataset.page === 'intervene'")
    assert_accessible(page, "intervention page")
    page.locator("#begin").click()
    _wait_steps(page, _wait_driver(page, "robot"), 1)
    # The keyboard: hold the space bar, steer with ↓ (retract), release.
    page.keyboard.down("Space")
    page.keyboard.down("ArrowDown")
    _wait_steps(page, _wait_driver(page, "human"))
    page.keyboard.up("ArrowDown")
    page.keyboard.up("Space")
    _wait_steps(page, _wait_driver(page, "robot"), 1)
    # The gamepad: hold the right trigger (button 7), release.
    page.evaluate("() => { window.__pad.buttons[7] = {pressed: true, touched: true, value: 1}; }")
    _wait_steps(page, _wait_driver(page, "human"))
    page.evaluate("() => { window.__pad.buttons[7] = {pressed: false, touched: false, value: 0}; }")
    _wait_driver(page, "robot")
    trajectory = int(_data(page, "episode"))
    # A reload mid-rollout: held where it stood, the robot driving, until Continue.
    page.reload()
    wait_for_js(page, "() => document.querySelector('#app').dataset.held === '1'")
    assert int(_data(page, "episodeStart")) > 0
    assert int(_data(page, "episode")) == trajectory
    page.locator("#continue").click()
    _wait_driver(page, "robot")
    deadline = time.monotonic() + 60  # the robot drives the rollout to its end
    while not _complete(hg_server, trajectory):
        assert time.monotonic() < deadline, "the rollout never ended"
        page.wait_for_timeout(200)
    context.close()
    with unit_of_work(hg_server.factory) as s:
        traj = s.get(Trajectory, trajectory)
        assert traj is not None
        assert traj.kind == TrajectoryKind.HG_ROLLOUT
        steps = list(
            s.scalars(select(Step).where(Step.trajectory_id == trajectory).order_by(Step.t))
        )
    drivers = [st.driver for st in steps]
    assert Driver.HUMAN in drivers
    assert drivers[0] == Driver.ROBOT
    human = [st for st in steps if st.driver == Driver.HUMAN]
    assert any(st.raw_input and st.raw_input["device"] == "gamepad" for st in human)
    assert any(st.control_extension == -1.0 for st in human)  # the ↓ key's command, stored
    for st in human:
        assert st.raw_input is not None
    for st in steps:
        if st.driver == Driver.ROBOT:
            assert st.raw_input is None
        for column in TIMED:
            assert getattr(st, column) is not None, (st.t, column)
    with_rtt = [st for st in steps if st.round_trip_ms is not None]
    assert len(with_rtt) >= len(steps) - 2  # all but each (resumed) episode's first step
