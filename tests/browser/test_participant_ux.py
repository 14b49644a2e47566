"""The participant's page in real Chromium under the real CSP, at 800×600: scrubbing the
labelling replay (click, keys, during play and pause) stores each label on the frame shown;
the frame survives a reload; Back/Forward shows the server's current step; questionnaire
drafts survive a reload; every control is in view; the canvas follows a resize.

A short protocol (consent, questionnaire, the robot's run, one practice demo, one practice
rollout) keeps the walk short; the browser asks for reduced motion. The pilot's full walk
is `test_participant_browser.py`.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, Page, expect, sync_playwright
from sqlalchemy import select

from api.live import LiveServer, live_server
from browser.axe import assert_accessible, axe_violations
from browser.conftest import CHROMIUM, CHROMIUM_ARGS
from browser.waiting import csp_violations, wait_for_js
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Label

pytestmark = pytest.mark.browser

PROTOCOL = """
name: ux
version: "1"
title: "UX walk"
settings:
  control_hz: 10
  horizon: 30
  control_bounds: {rotation_deg: 1.5, extension_cm: 1.0}
  playback_speed: 1.0
  allow_hc_redo: false
  max_hc_attempts: 1
  policy_preset: fast
  labelling: {min_fraction: 0.5}
  seed: 7
phases:
  - kind: consent
    id: consent
    version: "ux-1"
    text: "A short walk through the participant's pages."
  - kind: questionnaire
    id: before
    questionnaire: ux
    items:
      - {type: likert, id: ease, text: "I use computers every day.", anchors: ["no", "yes"]}
      - {type: nasa_tlx}
  - kind: watch_robot
    id: watch_robot
    n: 1
  - kind: practice_hc
    id: practice_hc
    n: 1
  - kind: practice_rc
    id: practice_rc
    n: 1
"""

VIEWPORT = {"width": 800, "height": 600}


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    """Chromium with its back/forward cache on, as a participant's browser has it
    (Playwright turns it off by default; the stale page of Back/Forward comes from it)."""
    if not Path(CHROMIUM).exists() and shutil.which("chromium") is None:
        pytest.skip("Debian's chromium is not installed (.ci/run installs it)")
    with sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=CHROMIUM,
            args=CHROMIUM_ARGS,
            ignore_default_args=["--disable-back-forward-cache"],
        )
        yield b
        b.close()


@pytest.fixture
def ux_server(sqlite_url: str, policy_dir: Path, tmp_path: Path) -> Iterator[LiveServer]:
    protocol = tmp_path / "ux.yaml"
    protocol.write_text(PROTOCOL)
    with live_server(sqlite_url, policy_dir, participants=1, protocol=protocol) as live:
        yield live


def page_is(page: Page, kind: str, timeout: float = 60_000) -> None:
    wait_for_js(page, f"document.querySelector('#app').dataset.page === '{kind}'", timeout)


def frame(page: Page) -> int:
    return int(page.evaluate("Number(document.querySelector('#app').dataset.frame)"))


def assert_in_view(page: Page, selectors: list[str]) -> None:
    """Each element's whole box lies inside the viewport (no scrolling needed)."""
    size = page.viewport_size
    assert size is not None
    assert page.evaluate("window.scrollY") == 0
    for sel in selectors:
        box = page.locator(sel).first.bounding_box()
        assert box is not None, sel
        assert box["x"] >= 0, (sel, box)
        assert box["y"] >= 0, (sel, box)
        assert box["x"] + box["width"] <= size["width"], (sel, box, size)
        assert box["y"] + box["height"] <= size["height"], (sel, box, size)


def labels_of(live: LiveServer, trajectory_id: int) -> dict[int, list[tuple[int, float, float]]]:
    with unit_of_work(live.factory) as db:
        rows = db.scalars(select(Label).where(Label.trajectory_id == trajectory_id)).all()
        out: dict[int, list[tuple[int, float, float]]] = {}
        for r in rows:
            out.setdefault(r.t, []).append((r.revision, r.rotation, r.extension))
    return out


def test_back_forward_drafts_scrubbing_and_small_screen(
    browser: Browser, ux_server: LiveServer
) -> None:
    context = browser.new_context(viewport=VIEWPORT, reduced_motion="reduce")
    page = context.new_page()
    refused = csp_violations(page)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{ux_server.base_url}/p/{ux_server.tokens[0]}")
    page_is(page, "consent")
    assert_accessible(page, "consent")
    # The participant leaves the consent form for another page and consents from there
    # (the same session); Back brings the app back from the browser's back/forward cache
    # with its old DOM: it must show the current step, not the form.
    page.goto(f"{ux_server.base_url}/admin/")
    answer = page.request.post(
        f"{ux_server.base_url}/api/participant/consent",
        data={"phase_index": 0, "version": "ux-1", "agree": True},
    )
    assert answer.ok, answer.text()
    page.go_back(wait_until="commit")
    page_is(page, "questionnaire")
    assert page.evaluate("document.body.dataset.restored") == "1", "not from the bfcache"
    expect(page.get_by_role("heading", name="Consent")).to_have_count(0)
    # And Forward then Back again: still the current step.
    page.go_forward(wait_until="commit")
    page.go_back(wait_until="commit")
    page_is(page, "questionnaire")

    # A questionnaire draft survives a reload; an unmoved NASA-TLX slider reads "not
    # answered", never its midpoint.
    assert_accessible(page, "questionnaire")
    sliders = page.locator("input[type=range]")
    assert sliders.count() == 6
    assert sliders.first.get_attribute("aria-valuetext") == "not answered"
    page.locator("fieldset.question input[type=radio]").last.check()
    sliders.nth(0).focus()
    page.keyboard.press("ArrowRight")
    moved = sliders.nth(0).input_value()
    assert sliders.nth(0).get_attribute("aria-valuetext") is None
    page.reload()
    page_is(page, "questionnaire")
    expect(page.locator("fieldset.question input[type=radio]").last).to_be_checked()
    assert page.locator("input[type=range]").nth(0).input_value() == moved
    assert page.locator("input[type=range]").nth(1).get_attribute("aria-valuetext") == (
        "not answered"
    )
    for i in range(1, 6):
        page.locator("input[type=range]").nth(i).focus()
        page.keyboard.press("ArrowLeft")
    page.get_by_role("button", name="Submit answers").click()
    page_is(page, "watch_robot")
    drafts_left = page.evaluate(
        "Object.keys(localStorage).filter(k => k.startsWith('lfd.draft.questionnaire'))"
    )
    # Reduced motion asked for: the robot's run waits for Play (nothing moves by itself).
    play_run = page.get_by_role("button", name="Play the robot's run")
    expect(play_run).to_be_enabled(timeout=30_000)
    page.wait_for_timeout(300)
    assert page.locator("#watch-step").inner_text() == ""
    expect(page.get_by_role("button", name="Continue")).to_be_disabled()
    play_run.click()
    expect(page.get_by_role("button", name="Continue")).to_be_enabled(timeout=30_000)
    page.get_by_role("button", name="Continue").click()
    page_is(page, "teleop")
    assert drafts_left == [], "the draft goes once the server has the answers"

    # Teleop at 800×600: the controls in view before Begin; after the outcome, the reason
    # only Continue is offered.
    page.locator("#use-keyboard").click()
    # The pile is drawn before Begin, so the participant can look at it first.
    wait_for_js(page, "document.querySelector('#app').dataset.preview === '1'")
    assert_in_view(page, ["#begin", "#teleop-legend", "canvas.overlay"])
    assert_accessible(page, "teleop before Begin")
    page.locator("#begin").click()
    wait_for_js(page, "document.querySelector('#app').dataset.episode !== undefined")
    assert_in_view(page, ["canvas.overlay", ".inset-box canvas"])
    inset = page.locator(".inset-box canvas").bounding_box()
    scene = page.locator("canvas.overlay").bounding_box()
    assert inset is not None
    assert scene is not None
    assert inset["width"] * inset["height"] <= scene["width"] * scene["height"] / 36
    focused = page.evaluate("document.activeElement && document.activeElement.tagName")
    assert focused != "BODY", "focus must not fall to the page body during a demo"
    page.keyboard.down("ArrowUp")
    wait_for_js(page, "Number(document.querySelector('#app').dataset.acked || -1) >= 2")
    # The participant's words: time left, moves saved, a connection that is good or slow.
    panel = page.locator("aside.panel").inner_text()
    for jargon in ("Latency", "Saved up to", " ms", "loss"):
        assert jargon not in panel, (jargon, panel)
    assert "Time left" in panel
    expect(page.locator("#acked")).to_have_text("saved")
    expect(page.locator("#outcome")).to_be_visible(timeout=30_000)
    page.keyboard.up("ArrowUp")
    failed = "fail" in (page.locator("#outcome").get_attribute("class") or "")
    # This part allows no redo: an unsuccessful demo says so beside "Continue".
    expect(page.locator("#redo-rule")).to_have_count(1 if failed else 0)
    if failed:
        expect(page.locator("#redo-rule")).to_contain_text("no redo")
    assert_accessible(page, "teleop outcome")
    # The server has moved on to labelling; the window regaining focus (or the tab shown
    # again) leaves the outcome on screen until the participant continues.
    page.evaluate("window.dispatchEvent(new Event('focus'))")
    page.evaluate("document.dispatchEvent(new Event('visibilitychange'))")
    page.wait_for_timeout(500)
    expect(page.locator("#outcome")).to_be_visible()
    page.get_by_role("button", name="Continue").click()

    # Labelling at 800×600: every control in view.
    page_is(page, "label")
    expect(page.locator("#finish")).to_be_visible(timeout=30_000)
    controls = ["#play", "#scrub", "#finish", "canvas.overlay", "#strip", "#frame-info"]
    assert_in_view(page, controls)
    assert_accessible(page, "labelling")
    rollout = page.evaluate("fetch('/api/participant/rollout').then(r => r.json())")
    tid = int(rollout["trajectory_id"])
    steps = len(rollout["frames"]) - 1
    assert steps >= 10

    # Click on the bar: the frame jumps there (paused).
    scrub = page.locator("#scrub")
    box = scrub.bounding_box()
    assert box is not None
    page.mouse.click(box["x"] + box["width"] * 0.5, box["y"] + box["height"] / 2)
    mid = frame(page)
    assert abs(mid - (steps - 1) / 2) <= 2, (mid, steps)
    assert int(scrub.input_value()) == mid
    # Arrow keys on the bar: one frame each.
    scrub.focus()
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowLeft")
    target = mid + 1
    assert frame(page) == target

    overlay = page.locator("canvas.overlay")
    obox = overlay.bounding_box()
    assert obox is not None
    scale = obox["width"] / 120.0

    def drag_at(i: int, dx: float, dy: float) -> None:
        arm = rollout["frames"][i]["arm"]
        x, y = obox["x"] + arm[2] * scale, obox["y"] + obox["height"] - arm[3] * scale
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x + dx, y + dy, steps=4)
        assert_in_view(page, controls)  # the controls stay in view while dragging
        page.mouse.up()

    drag_at(target, 0, -40)
    wait_for_js(page, "!document.querySelector('#frame-info').textContent.includes('saving')")
    stored = labels_of(ux_server, tid)
    assert list(stored) == [target], stored

    # During play: a click on the bar jumps and the replay goes on from there.
    page.locator("#play").click()
    page.mouse.click(box["x"] + box["width"] * 0.15, box["y"] + box["height"] / 2)
    jumped = frame(page)
    assert jumped <= (steps - 1) * 0.15 + 3, (jumped, steps)
    wait_for_js(page, f"Number(document.querySelector('#app').dataset.frame) > {jumped}")
    expect(page.locator("#play")).to_have_text("Pause")
    page.locator("#play").click()

    # Revisit the labelled frame with the keys (Home, then arrows) and relabel it.
    scrub.focus()
    page.keyboard.press("Home")
    assert frame(page) == 0
    for _ in range(target):
        page.keyboard.press("ArrowRight")
    assert frame(page) == target
    drag_at(target, 30, -10)
    wait_for_js(page, "!document.querySelector('#frame-info').textContent.includes('saving')")
    stored = labels_of(ux_server, tid)
    assert [r[0] for r in sorted(stored[target])] == [1, 2], stored

    # The keyboard equivalent of holding a drag while playing: H holds, Space plays.
    overlay.focus()
    page.keyboard.press("h")
    page.keyboard.press("Space")
    wait_for_js(page, f"Number(document.querySelector('#app').dataset.frame) >= {target + 3}")
    page.keyboard.press("Space")
    page.keyboard.press("h")
    wait_for_js(page, "!document.querySelector('#frame-info').textContent.includes('saving')")
    held = labels_of(ux_server, tid)
    assert {target + 1, target + 2, target + 3} <= set(held), held

    # The frame position survives a reload.
    scrub.focus()
    page.keyboard.press("End")
    page.keyboard.press("ArrowLeft")
    here = frame(page)
    assert here == steps - 2
    page.reload()
    page_is(page, "label")
    wait_for_js(page, "document.querySelector('#app').dataset.frame !== undefined")
    assert frame(page) == here
    assert int(page.locator("#scrub").input_value()) == here

    # The bar's cue is text for screen readers, not colour only.
    strip_label = page.locator("#strip").get_attribute("aria-label") or ""
    assert "labelled" in strip_label, strip_label
    assert "unlabelled:" in strip_label, strip_label

    # The canvas follows a window resize.
    before = page.locator("canvas.overlay").bounding_box()
    page.set_viewport_size({"width": 1366, "height": 768})
    wait_for_js(
        page,
        f"document.querySelector('canvas.overlay').getBoundingClientRect().width > "
        f"{before['width'] if before else 0} + 50",
    )
    page.set_viewport_size(VIEWPORT)
    wait_for_js(
        page,
        "document.querySelector('canvas.overlay').getBoundingClientRect().bottom <= 600",
    )
    assert_in_view(page, controls)
    assert_accessible(page, "labelling after a resize")
    # The scan is not vacuous: an image without a text alternative is found.
    page.evaluate("document.querySelector('#app').append(document.createElement('img'))")
    assert "image-alt" in {v["id"] for v in axe_violations(page)}
    assert errors == []
    assert refused == []
    context.close()
