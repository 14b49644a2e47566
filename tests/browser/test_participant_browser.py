"""A participant completes the pilot protocol in real headless Chromium.

Teleoperation with the keyboard and with a gamepad injected into the page (browser test
tools cannot emulate gamepads: `navigator.getGamepads` is replaced by an init script and
the test moves its axes), labelling by dragging on the canvas, a reload in the middle of a
demonstration, the questionnaire; then the database must hold every step and label.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Browser, Page, expect
from sqlalchemy import func, select

from api.live import REPO_ROOT, LiveServer
from browser.axe import assert_accessible
from browser.waiting import csp_violations, wait_for_js
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Driver, Label, Step, TeleopPause, Trajectory, TrajectoryKind

pytestmark = pytest.mark.browser

FAKE_GAMEPAD = """
(() => {
  const buttons = Array.from({length: 17}, () => ({pressed: false, touched: false, value: 0}));
  window.__pad = {axes: [0, 0, 0, 0], buttons};
  navigator.getGamepads = () => [{
    id: "Fake Xbox Controller (STANDARD GAMEPAD)", index: 0, connected: true,
    mapping: "standard", timestamp: performance.now(),
    axes: window.__pad.axes.slice(), buttons: window.__pad.buttons.map(b => ({...b})),
    vibrationActuator: null, hapticActuators: [],
  }];
})();
"""
# The README's screenshots are refreshed only on request (LFD_UPDATE_SCREENSHOTS=1), so
# that `make test` leaves the working tree clean; otherwise they go to a scratch folder.
SHOTS = (
    REPO_ROOT / "docs" / "img"
    if os.environ.get("LFD_UPDATE_SCREENSHOTS") == "1"
    else Path(tempfile.gettempdir()) / "lfd-study-screenshots"
)
#: The pilot protocol's control rate (study_protocols/pilot.yaml): steps a second.
PILOT_HZ = 10


def page_kind(page: Page) -> str:
    return str(page.locator("#app").get_attribute("data-page") or "")


_seen = {"render": 0}


def wait_page(page: Page, kinds: tuple[str, ...], timeout_s: float = 60) -> str:
    """Wait for a freshly rendered page of one of `kinds` (not the one already shown)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        # One read of both attributes: the page may change between two separate reads.
        k, render = page.evaluate(
            "() => { const d = document.querySelector('#app').dataset;"
            " return [d.page || '', Number(d.render || 0)]; }"
        )
        if k in kinds and render != _seen["render"]:
            _seen["render"] = render
            return k
        page.wait_for_timeout(50)
    raise AssertionError(f"page stayed {page_kind(page)!r}, wanted {kinds}")


def consent_to_first_demo(page: Page) -> None:
    """Consent, instructions, and the trained robot watched to its end."""
    wait_page(page, ("consent",))
    page.get_by_label("I have read the above and agree to take part.").check()
    page.get_by_role("button", name="Continue").click()
    wait_page(page, ("instructions",))
    assert_accessible(page, "instructions")
    page.get_by_role("button", name="Continue").click()
    wait_page(page, ("watch_robot",))
    expect(page.get_by_role("button", name="Continue")).to_be_enabled(timeout=30_000)
    assert_accessible(page, "watch the robot")
    # The run's status is announced at its start and end, not per step.
    status = page.locator("#watch-status")
    assert status.get_attribute("aria-live") == "polite"
    expect(status).to_contain_text("Done")
    assert page.locator("#watch-step").get_attribute("aria-live") is None
    page.get_by_role("button", name="Continue").click()


def set_pad(page: Page, axes: list[float] | None = None, button: bool | None = None) -> None:
    page.evaluate(
        """([axes, button]) => {
          if (axes) window.__pad.axes = axes;
          if (button !== null) {
            window.__pad.buttons[0] = {pressed: button, touched: button, value: button ? 1 : 0};
          }
        }""",
        [axes, button],
    )


def data_int(page: Page, name: str) -> int:
    v = page.locator("#app").get_attribute(f"data-{name}")
    return -1 if v is None else int(v)


def finish_episode(page: Page) -> None:
    """Wait for the outcome and move on (keep an unsuccessful demo)."""
    expect(page.locator("#outcome")).to_be_visible(timeout=30_000)
    keep = page.get_by_role("button", name="Keep it and continue")
    if keep.count():
        keep.click()
    else:
        page.get_by_role("button", name="Continue").click()


def teleop_keyboard(page: Page, device_check: bool) -> None:
    if device_check:
        page.locator("#use-keyboard").click()
    page.locator("#begin").click()
    page.keyboard.down("ArrowUp")
    page.keyboard.down("a")
    finish_episode_after_keys(page)


def finish_episode_after_keys(page: Page) -> None:
    expect(page.locator("#outcome")).to_be_visible(timeout=30_000)
    page.keyboard.up("ArrowUp")
    page.keyboard.up("a")
    finish_episode(page)


def gamepad_check(page: Page) -> None:
    page.get_by_role("button", name="Change controller").click()
    expect(page.locator("#pad-prompt")).to_contain_text("Press any button")
    set_pad(page, button=True)
    expect(page.locator("#pad-prompt")).to_contain_text("move the stick")
    set_pad(page, button=False)
    for axes in ([-1, 0, 0, 0], [1, 0, 0, 0], [0, -1, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0]):
        set_pad(page, axes=axes)
        page.wait_for_timeout(80)
    # The gamepad panel at 800×600: the prompt, the directions and both choices in view.
    size = page.viewport_size
    page.set_viewport_size({"width": 800, "height": 600})
    for sel in ("#pad-prompt", "#checks", "#pad-done", "#use-keyboard"):
        box = page.locator(sel).bounding_box()
        assert box is not None, sel
        assert box["y"] >= 0, (sel, box)
        assert box["y"] + box["height"] <= 600, (sel, box)
        assert box["x"] + box["width"] <= 800, (sel, box)
    if size is not None:
        page.set_viewport_size(size)
    page.locator("#pad-done").click()


def label_by_dragging(page: Page, shot: bool) -> None:
    expect(page.locator("#finish")).to_be_visible(timeout=30_000)
    rollout: dict[str, Any] = page.evaluate("fetch('/api/participant/rollout').then(r => r.json())")
    canvas = page.locator("canvas.overlay")
    box = canvas.bounding_box()
    assert box is not None
    scale = box["width"] / 120.0

    def gripper_px(i: int) -> tuple[float, float]:
        arm = rollout["frames"][i]["arm"]
        return box["x"] + arm[2] * scale, box["y"] + box["height"] - arm[3] * scale

    def drag(i: int, dx: float, dy: float) -> None:
        x, y = gripper_px(i)
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + dx / 2, y + dy / 2, steps=3)
        page.mouse.move(x + dx, y + dy, steps=3)
        page.mouse.up()

    steps = len(rollout["frames"]) - 1
    # Frame 0: drag forward along the arm; then replace it (an edit, history kept).
    drag(0, 0, -30)
    expect(page.locator("#frame-info")).to_contain_text("extension")
    drag(0, 25, -10)
    # A few frames one by one with the step button.
    for _ in range(3):
        page.get_by_role("button", name="Step ▶").click()
        i = int(page.locator("#scrub").input_value())
        drag(i, -20, -20)
    # Keyboard only: focus the canvas, nudge the correction with the arrows, Enter saves it.
    page.get_by_role("button", name="Step ▶").click()
    labelled = data_int(page, "labelled")
    canvas.focus()
    page.keyboard.press("ArrowUp")
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("Enter")
    expect(page.locator("#frame-info")).to_contain_text("rotation 0.25, extension 0.25")
    assert data_int(page, "labelled") == labelled + 1
    # Then hold a drag while playing: every frame shown gets the held vector.
    page.locator("#play").click()
    i = int(page.locator("#scrub").input_value())
    x, y = gripper_px(i)
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 15, y - 25, steps=4)
    if shot:
        page.wait_for_timeout(200)
        page.screenshot(path=str(SHOTS / "labelling.png"))
    deadline = time.monotonic() + 30
    needed = rollout["required_steps"]
    while data_int(page, "labelled") < max(needed, min(steps, 8)) and time.monotonic() < deadline:
        page.wait_for_timeout(100)
    page.mouse.up()
    expect(page.locator("#finish")).to_be_enabled(timeout=10_000)
    page.locator("#finish").click()


def test_participant_completes_pilot_in_chromium(
    browser: Browser, browser_server: LiveServer
) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    context = browser.new_context(viewport={"width": 1366, "height": 768})
    context.add_init_script(FAKE_GAMEPAD)
    page = context.new_page()
    refused = csp_violations(page)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{browser_server.base_url}/p/{browser_server.tokens[0]}")
    assert "/p/" not in page.url, "the token must leave the address bar"

    consent_to_first_demo(page)

    # practice_hc: the keyboard, after the device check offers it.
    wait_page(page, ("teleop",))
    teleop_keyboard(page, device_check=True)

    # practice_rc: labelling by dragging.
    wait_page(page, ("label",))
    label_by_dragging(page, shot=False)

    # initial demo 1: the injected gamepad; a reload in the middle resumes at the same step.
    wait_page(page, ("teleop",))
    # The header tells the place within the phase, not only the phase.
    expect(page.locator("#progress")).to_contain_text("demonstration 1 of 2")
    gamepad_check(page)
    page.locator("#begin").click()
    set_pad(page, axes=[-0.6, -1.0, 0, 0])
    wait_for_js(page, "Number(document.querySelector('#app').dataset.step || 0) >= 12")
    page.screenshot(path=str(SHOTS / "teleop.png"))
    trajectory_id = data_int(page, "episode")
    set_pad(page, axes=[0, 0, 0, 0])
    read_at = time.monotonic()
    before = page.evaluate("Number(document.querySelector('#app').dataset.step)")
    page.reload()
    unloaded_by = time.monotonic()  # the old page is gone once the new one has loaded
    _seen["render"] = 0
    wait_page(page, ("teleop",))
    wait_for_js(page, "document.querySelector('#app').dataset.episode !== undefined")
    assert data_int(page, "episode") == trajectory_id
    # The step the server resumed the episode at.
    resumed = data_int(page, "episode-start")
    with unit_of_work(browser_server.factory) as db:
        stored = db.scalars(
            select(Step.t).where(Step.trajectory_id == trajectory_id, Step.t < resumed)
        ).all()
    # Every step executed before the reload is stored once, and the episode continues right
    # after the last of them: at the step the page showed, or later by the steps the page
    # went on sending at its control rate (10 Hz) until it unloaded, and one or two that
    # were still in flight (a loaded machine takes a few periods to reload).
    assert list(stored) == list(range(resumed))
    went_on = int((unloaded_by - read_at) * PILOT_HZ) + 1
    assert before <= resumed <= before + went_on + 2, (before, resumed, went_on)
    # The resumed demonstration waits for Continue or a gamepad button: the stick held
    # meanwhile drives nothing, and the stand-still is stored once it goes on.
    expect(page.locator("#continue")).to_be_visible()
    set_pad(page, axes=[0.4, -1.0, 0, 0], button=False)
    page.wait_for_timeout(600)  # six control periods: a page that did not wait sends 6 steps
    with unit_of_work(browser_server.factory) as db:
        n = db.scalar(select(func.count()).where(Step.trajectory_id == trajectory_id))
    assert n == resumed, "steps were sent before Continue"
    set_pad(page, button=True)
    expect(page.locator("#continue")).to_be_hidden()
    set_pad(page, button=False)
    finish_episode(page)
    with unit_of_work(browser_server.factory) as db:
        pauses = db.scalars(
            select(TeleopPause).where(TeleopPause.trajectory_id == trajectory_id)
        ).all()
        assert [p.t for p in pauses] == [resumed]
        assert pauses[0].seconds >= 0.6

    # Remaining demos and rollouts in the counterbalanced order, with the keyboard.
    deadline = time.monotonic() + 150
    while True:
        assert time.monotonic() < deadline
        kind = wait_page(page, ("teleop", "review", "label", "questionnaire", "waiting", "done"))
        if kind == "teleop":
            page.get_by_role("button", name="Change controller").click()
            teleop_keyboard(page, device_check=True)
        elif kind == "review":
            finish_episode(page)
        elif kind == "label":
            label_by_dragging(page, shot=True)
        elif kind == "questionnaire":
            for fieldset in page.locator("fieldset.question").all():
                fieldset.locator("input[type=radio]").last.check()
            page.get_by_role("button", name="Submit answers").click()
            wait_for_js(page, "document.querySelector('#app').dataset.page !== 'questionnaire'")
        elif kind == "waiting":
            # The page turns into the next one by itself; it speaks of progress, not loss.
            assert "loss" not in page.locator("#app").inner_text()
        else:
            break
    expect(page.get_by_role("heading", name="Thank you")).to_be_visible()
    assert errors == []
    assert refused == []

    with unit_of_work(browser_server.factory) as db:
        trajectories = db.scalars(select(Trajectory)).all()
        human = [
            t
            for t in trajectories
            if t.kind in (TrajectoryKind.PRACTICE_HC, TrajectoryKind.HC_DEMO)
        ]
        assert len([t for t in human if t.kept]) == 5
        for t in human:
            ts = db.scalars(select(Step.t).where(Step.trajectory_id == t.id).order_by(Step.t)).all()
            assert ts, t.id
            assert list(ts) == list(range(len(ts))), t.id
        devices = {
            d["device"]
            for d in db.scalars(select(Step.raw_input).where(Step.raw_input.is_not(None))).all()
            if d is not None
        }
        assert devices == {"keyboard", "gamepad"}
        labelled = [
            t
            for t in trajectories
            if t.kind in (TrajectoryKind.PRACTICE_RC, TrajectoryKind.RC_ROLLOUT)
        ]
        assert len([t for t in labelled if t.kept]) == 3
        edits = db.scalar(select(func.count()).select_from(Label).where(Label.revision > 1))
        assert edits is not None
        assert edits >= 1
        # Latency, recorded for every human step and label the browser gave (issue 15).
        untimed = (
            select(func.count())
            .select_from(Step)
            .where(
                Step.driver == Driver.HUMAN,
                Step.client_time.is_(None)
                | Step.client_frame_t.is_(None)
                | Step.server_received_at.is_(None)
                | Step.server_step_ms.is_(None),
            )
        )
        assert db.scalar(untimed) == 0
        no_delay = select(func.count()).select_from(Label).where(Label.frame_delay_ms.is_(None))
        assert db.scalar(no_delay) == 0
    context.close()


def test_server_restart_mid_demo_reconnects_without_replaying(
    browser: Browser, browser_server: LiveServer
) -> None:
    """The page reconnects by itself (backoff) after a restart; commands held while offline
    are never sent: the interrupted demo keeps exactly its acknowledged steps and the slot
    restarts as a new attempt (the engine's rule for a crash or restart)."""
    context = browser.new_context(viewport={"width": 1366, "height": 768})
    page = context.new_page()
    refused = csp_violations(page)
    _seen["render"] = 0
    page.goto(f"{browser_server.base_url}/p/{browser_server.tokens[1]}")
    consent_to_first_demo(page)
    wait_page(page, ("teleop",))
    page.locator("#use-keyboard").click()
    page.locator("#begin").click()
    page.keyboard.down("ArrowUp")
    wait_for_js(page, "Number(document.querySelector('#app').dataset.step || 0) >= 6")
    first = data_int(page, "episode")
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    browser_server.restart()  # the key stays held: the page must not send while offline
    expect(page.locator("#conn")).to_contain_text("Connected.", timeout=30_000)
    wait_for_js(
        page, f"document.querySelector('#app').dataset.episode !== '{first}'", timeout=30_000
    )
    # A demonstration the page restarted by itself waits for Continue (nothing is sent).
    expect(page.locator("#continue")).to_be_visible(timeout=10_000)
    wait_for_js(page, "document.querySelector('#app').dataset.step === '0'")
    page.locator("#continue").click()
    wait_for_js(page, "Number(document.querySelector('#app').dataset.step || 0) >= 3")
    page.keyboard.up("ArrowUp")
    assert errors == []
    assert refused == []
    second = data_int(page, "episode")
    with unit_of_work(browser_server.factory) as db:
        old = db.get(Trajectory, first)
        new = db.get(Trajectory, second)
        assert old is not None
        assert new is not None
        assert old.status.value == "incomplete"
        assert (new.slot, new.attempt) == (old.slot, old.attempt + 1)
        for t in (old, new):
            ts = db.scalars(select(Step.t).where(Step.trajectory_id == t.id).order_by(Step.t)).all()
            assert list(ts) == list(range(len(ts)))
    context.close()
