"""One tab at a time and the experimenter's pause, in Chromium with the person's controls.

A second tab opened mid-demonstration takes over: the new tab drives, the old one says so
in plain words and can take the study back; every acknowledged step is stored once, the
steps contiguous. An experimenter's pause reaches an open labelling page within a second
and, once shown, no label is refused: the page takes none, and one refused in the moment
before is sent again after the resume.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, Page, Response, expect
from sqlalchemy import select

from api.bots import drive, open_socket, start, to_teleop
from api.live import LiveServer, live_server
from browser.axe import assert_accessible
from browser.waiting import wait_for_js
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Label, ParticipantStatus, Step
from lfd_study.study.enrolment import set_participant_status
from lfd_study.study.sessions import live_states

LONG_DEMOS = Path(__file__).with_name("protocols") / "pilot_long_demos.yaml"
TAKEOVER = "This study is open in another tab — continue there, or take it back here."


def _data(page: Page, name: str) -> int:
    v = page.locator("#app").get_attribute(f"data-{name}")
    return -1 if v is None else int(v)


def _teleop_tab(page: Page, url: str) -> None:
    page.goto(url)
    wait_for_js(page, "document.querySelector('#app').dataset.page === 'teleop'")
    # The device check comes first in a tab that has not made its choice yet.
    wait_for_js(page, "document.querySelector('#use-keyboard, #begin, #continue') !== null")
    if page.locator("#use-keyboard").count():
        page.locator("#use-keyboard").click()


@pytest.fixture
def long_demo_server(sqlite_url: str, policy_dir: Path) -> Iterator[LiveServer]:
    """The pilot with 30 s demonstrations: the one demo outlasts both take-overs."""
    with live_server(sqlite_url, policy_dir, protocol=LONG_DEMOS, worker=False) as live:
        yield live


def test_a_second_tab_takes_over_and_the_first_takes_it_back(
    browser: Browser, long_demo_server: LiveServer
) -> None:
    browser_server = long_demo_server
    token = browser_server.tokens[0]
    to_teleop(browser_server, token)
    context = browser.new_context(viewport={"width": 1024, "height": 700})
    first = context.new_page()
    # Retracting (never singulating): the demonstration lasts its whole 30 s.
    _teleop_tab(first, f"{browser_server.base_url}/p/{token}")
    first.locator("#begin").click()
    first.keyboard.down("ArrowDown")
    wait_for_js(first, "Number(document.querySelector('#app').dataset.step || 0) >= 5")
    trajectory_id = _data(first, "episode")

    second = context.new_page()
    _teleop_tab(second, f"{browser_server.base_url}/app/")
    # The old tab says what happened and offers the way back; it drives nothing more.
    expect(first.locator("#takeover")).to_have_text(TAKEOVER, timeout=10_000)
    expect(first.get_by_role("button", name="Take it back here")).to_be_visible()
    first.keyboard.up("ArrowDown")
    acked_first = _data(first, "acked")
    assert_accessible(first, "the tab that was taken over")
    # The new tab resumes the same demonstration where it is stored, held for Continue.
    expect(second.locator("#continue")).to_be_visible(timeout=10_000)
    assert _data(second, "episode") == trajectory_id
    resumed = _data(second, "episode-start")
    assert resumed > acked_first  # every step the old tab saw acknowledged is kept
    second.locator("#continue").click()
    second.keyboard.down("ArrowDown")
    wait_for_js(second, f"Number(document.querySelector('#app').dataset.step) >= {resumed + 4}")
    second.keyboard.up("ArrowDown")

    # Taking it back: the first tab drives again, the second says so.
    first.get_by_role("button", name="Take it back here").click()
    expect(second.locator("#takeover")).to_have_text(TAKEOVER, timeout=10_000)
    acked_second = _data(second, "acked")
    expect(first.locator("#continue")).to_be_visible(timeout=10_000)
    back_at = _data(first, "episode-start")
    assert back_at > acked_second
    first.locator("#continue").click()
    first.keyboard.down("ArrowDown")
    wait_for_js(first, f"Number(document.querySelector('#app').dataset.step) >= {back_at + 3}")
    first.keyboard.up("ArrowDown")
    acked_last = _data(first, "acked")
    context.close()

    deadline = time.monotonic() + 10
    while True:
        with unit_of_work(browser_server.factory) as db:
            ts = list(db.scalars(select(Step.t).where(Step.trajectory_id == trajectory_id)))
        if len(ts) > acked_last or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    # Every acknowledged step stored once (t is unique per trajectory), none skipped.
    assert sorted(ts) == list(range(len(ts)))
    assert len(ts) > max(acked_first, acked_second, acked_last)


def _to_labelling(server: LiveServer, token: str) -> None:
    """The practice demonstration through the socket; the practice rollout is next."""
    c = to_teleop(server, token)
    with open_socket(server.ws_url, token) as ws:
        ep = drive(ws, start(ws))
    assert ep.end is not None
    assert c.get("/api/participant/state").json()["task"]["kind"] == "label"


def _set_status(server: LiveServer, token_index: int, status: ParticipantStatus) -> None:
    with unit_of_work(server.factory) as s:
        pid = _participant_id(server, token_index)
        set_participant_status(s, pid, status, reason="test", actor="admin:test")


def _participant_id(server: LiveServer, token_index: int) -> int:
    from lfd_study.api.ws.step_store import participant_id_for_token

    return participant_id_for_token(server.factory, server.tokens[token_index])


def test_a_pause_reaches_the_labelling_page_and_no_label_is_lost(
    browser: Browser, browser_server: LiveServer
) -> None:
    token = browser_server.tokens[1]
    _to_labelling(browser_server, token)
    context = browser.new_context(viewport={"width": 1024, "height": 700})
    page = context.new_page()
    refused: list[tuple[float, str]] = []

    def on_response(r: Response) -> None:
        if "/labels/" in r.url and r.status >= 400:
            refused.append((time.monotonic(), r.url))

    page.on("response", on_response)
    page.goto(f"{browser_server.base_url}/p/{token}")
    wait_for_js(page, "document.querySelector('#app').dataset.page === 'label'")
    wait_for_js(page, "document.querySelector('#app').dataset.labelled !== undefined")
    overlay = page.locator("canvas.overlay")
    overlay.focus()
    page.keyboard.press("ArrowUp")
    page.keyboard.press("Enter")  # frame 1 labelled and saved
    wait_for_js(page, "document.querySelector('#app').dataset.labelled === '1'")

    _set_status(browser_server, 1, ParticipantStatus.PAUSED)
    paused_at = time.monotonic()
    expect(page.locator("#paused-overlay")).to_be_visible(timeout=5_000)
    shown = time.monotonic() - paused_at
    shown_at = time.monotonic()
    assert shown < 1.0, f"the pause took {shown:.2f} s to reach the page"
    assert_accessible(page, "the paused labelling page")
    # The page takes no input while paused: keys and the transport do nothing.
    page.keyboard.press(".")
    page.keyboard.press("ArrowUp")
    page.keyboard.press("Enter")
    assert page.locator("#app").get_attribute("data-labelled") == "1"

    _set_status(browser_server, 1, ParticipantStatus.ACTIVE)
    expect(page.locator("#paused-overlay")).to_be_hidden(timeout=5_000)
    overlay.focus()
    page.keyboard.press(".")
    page.keyboard.press("ArrowDown")
    page.keyboard.press("Enter")
    wait_for_js(page, "document.querySelector('#app').dataset.labelled === '2'")
    wait_for_js(page, "!document.querySelector('#frame-info').textContent.includes('saving')")
    assert [url for at, url in refused if at >= shown_at] == [], "a label was refused"
    with unit_of_work(browser_server.factory) as db:
        ts = sorted(db.scalars(select(Label.t)))
    assert ts == [0, 1]
    with unit_of_work(browser_server.factory) as db:
        states = live_states(db, [_participant_id(browser_server, 1)])
    assert next(iter(states.values())).status == "active"
    context.close()
