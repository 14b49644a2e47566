"""An online study in real headless Chromium, through one shareable link.

Six browsers open the link at once and land in balanced orders; a second browser with the
same PROLIFIC_PID resumes the same participant; a failed comprehension quiz ends with the
screen-out code and the panel redirect; a participant who finishes sees the completion
code and is redirected; leaving the tab in the middle of a demonstration is in the
interaction log against that trajectory.

Headless Chromium keeps every page visible (no window to minimise or tab to switch to), so
the hidden tab is the browser's own ``visibilitychange`` event dispatched with
``document.visibilityState`` reading "hidden" — what the page's listeners see when a
person switches tabs. The panel's site is answered by Playwright's router (no network).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, BrowserContext, Page, expect
from sqlalchemy import select
from tests.conftest import _copy_sqlite

from api.live import LiveServer, live_server
from browser.axe import assert_accessible
from lfd_study.api.admin import auth
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import OrderAssignment, Trajectory
from lfd_study.db.remote_models import ExternalId, InteractionEvent
from lfd_study.study import interactions, recruitment
from study.helpers import protocol_path

pytestmark = pytest.mark.browser
PASSWORD = "correct horse battery staple"


@pytest.fixture(scope="module")
def remote(
    sqlite_template: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[LiveServer, str]]:
    """One server for the module: the remote protocol and its Prolific-style link."""
    root = tmp_path_factory.mktemp("remote")
    db = root / "study.sqlite3"
    _copy_sqlite(sqlite_template, db)
    with live_server(
        f"sqlite:///{db}", root / "policies", participants=1,
        protocol=protocol_path("remote.yaml"), worker=False,
    ) as live:  # fmt: skip
        names, key = recruitment.PANEL_PRESETS["prolific"]
        with unit_of_work(live.factory) as s:
            auth.create_account(s, "alice", PASSWORD)
            link = recruitment.configure_link(
                s, live.study_id, is_open=True, cap=None, id_params=names, key_param=key,
                actor="test",
            )  # fmt: skip
            token = link.token
        yield live, f"{live.base_url}/r/{token}"


def _context(browser: Browser) -> BrowserContext:
    ctx = browser.new_context(viewport={"width": 1000, "height": 760})
    ctx.route(
        "https://panel.example/**",
        lambda route: route.fulfill(status=200, content_type="text/html", body="<p>panel</p>"),
    )
    return ctx


def _link(url: str, pid: str) -> str:
    return f"{url}?PROLIFIC_PID={pid}&STUDY_ID=st&SESSION_ID=se-{pid}"


def _page_is(page: Page, kind: str, timeout_s: float = 30) -> None:
    expect(page.locator(f"#app[data-page='{kind}']")).to_be_attached(timeout=timeout_s * 1000)


def _code(page: Page) -> str:
    text = page.locator("#progress").inner_text()
    return text.split("·")[0].replace("Participant", "").strip()


def _consent(page: Page) -> None:
    _page_is(page, "consent")
    page.get_by_label("I have read the above and agree to take part.").check()
    page.get_by_role("button", name="Continue").click()
    _page_is(page, "quiz")


def _answer(page: Page, option: int) -> None:
    page.locator(f"#q-goal-{option}").check()
    page.get_by_role("button", name="Check my answers").click()


def test_six_simultaneous_visits_land_in_balanced_orders(
    remote: tuple[LiveServer, str], browser: Browser
) -> None:
    live, url = remote
    contexts = [_context(browser) for _ in range(6)]
    pages = [c.new_page() for c in contexts]
    for i, page in enumerate(pages):  # all six navigations start before any is waited for
        page.evaluate(f"location.href = {_link(url, f'six{i}')!r}")
    for page in pages:
        _page_is(page, "consent")
    assert len({_code(p) for p in pages}) == 6
    with unit_of_work(live.factory) as s:
        rows = s.execute(
            select(ExternalId.values, OrderAssignment.order_index)
            .join(OrderAssignment, OrderAssignment.participant_id == ExternalId.participant_id)
            .where(ExternalId.study_id == live.study_id)
        ).all()
    mine = Counter(order for values, order in rows if values["PROLIFIC_PID"].startswith("six"))
    assert mine == {0: 3, 1: 3}
    for c in contexts:
        c.close()


def test_a_revisit_with_the_same_panel_id_resumes_the_participant(
    remote: tuple[LiveServer, str], browser: Browser
) -> None:
    _, url = remote
    first = _context(browser)
    page = first.new_page()
    page.goto(_link(url, "again1"))
    _consent(page)
    code = _code(page)
    first.close()
    # Another browser (no cookie), the same PROLIFIC_PID: the same participant, where they were.
    second = _context(browser)
    page = second.new_page()
    page.goto(_link(url, "again1"))
    _page_is(page, "quiz")
    assert _code(page) == code
    second.close()


def test_a_failed_quiz_screens_out_with_its_code_and_redirect(
    remote: tuple[LiveServer, str], browser: Browser
) -> None:
    _, url = remote
    ctx = _context(browser)
    page = ctx.new_page()
    page.goto(_link(url, "screen1"))
    _consent(page)
    assert_accessible(page, "quiz")
    _answer(page, 0)
    expect(page.locator("#quiz-intro")).to_contain_text("1 try left")
    expect(page.locator("#wrong-goal")).to_be_visible()
    _answer(page, 0)
    _page_is(page, "stopped")
    expect(page.locator("#completion")).to_have_attribute("data-ending", "screened_out")
    expect(page.locator("#completion-code")).to_have_text("SCREEN9")
    page.wait_for_url("https://panel.example/complete?cc=SCREEN9&pid=screen1", timeout=15_000)
    ctx.close()


def _hide_and_show_tab(page: Page) -> None:
    for state in ("hidden", "visible"):
        page.evaluate(
            """(state) => {
              const as = (value) => ({value, configurable: true});
              Object.defineProperty(document, 'visibilityState', as(state));
              Object.defineProperty(document, 'hidden', as(state === 'hidden'));
              document.dispatchEvent(new Event('visibilitychange'));
            }""",
            state,
        )


def test_completion_shows_the_code_and_redirects_and_a_hidden_tab_is_logged(
    remote: tuple[LiveServer, str], browser: Browser
) -> None:
    live, url = remote
    ctx = _context(browser)
    page = ctx.new_page()
    page.goto(_link(url, "done1"))
    _consent(page)
    _answer(page, 1)
    episode = None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        kind = page.locator("#app").get_attribute("data-page")
        if kind == "questionnaire":
            page.locator("input[type=radio][value='2']").check()
            page.get_by_role("button", name="Submit answers").click()
            expect(page.locator("#app[data-page='questionnaire']")).to_have_count(0)
        elif kind == "teleop" and page.locator("#outcome").count():
            page.get_by_role("button", name="Continue").click()
            expect(page.locator("#outcome")).to_have_count(0)
        elif kind == "teleop":
            page.locator("#use-keyboard").click(timeout=30_000)  # after the browser check
            page.locator("#begin").click()
            page.keyboard.down("ArrowUp")
            expect(page.locator("#app[data-episode]")).to_be_attached()
            episode = int(page.locator("#app").get_attribute("data-episode") or 0)
            _hide_and_show_tab(page)
            # The outcome, or (the demonstration was the last phase) the completion page:
            # the socket of a finished participant is closed and the page moves on by itself.
            expect(page.locator("#outcome, #completion").first).to_be_visible(timeout=30_000)
            page.keyboard.up("ArrowUp")
        elif kind == "done":
            break
        page.wait_for_timeout(100)
    _page_is(page, "done")
    expect(page.locator("#completion-code")).to_have_text("DONE123")
    expect(page.locator("#consent-copy")).to_be_visible()  # (axe would race the redirect)
    page.wait_for_url("https://panel.example/complete?cc=DONE123&pid=done1", timeout=15_000)
    ctx.close()
    assert episode
    with unit_of_work(live.factory) as s:
        pid = next(
            e.participant_id
            for e in s.scalars(select(ExternalId).where(ExternalId.study_id == live.study_id))
            if e.values["PROLIFIC_PID"] == "done1"
        )
        deadline = time.monotonic() + 15
        while True:  # the beacon is sent as the tab hides; the flush timer sends the rest
            events, hidden = interactions.participant_log(s, pid)
            if any(e.event == "visible" for e in events) or time.monotonic() > deadline:
                break
            s.rollback()
            time.sleep(0.2)
        logged = [
            (e.event, e.trajectory_id, e.phase_id)
            for e in events
            if e.event in ("hidden", "visible")
        ]
        traj = s.get_one(Trajectory, episode)
        assert ("hidden", episode, traj.phase_id) in logged
        assert ("visible", episode, traj.phase_id) in logged
        assert episode in hidden
        assert s.scalar(select(InteractionEvent.id).where(InteractionEvent.participant_id == pid))
    # The dashboard shows the log and flags the trajectory; the recruitment panel its link.
    admin = _context(browser)
    page = admin.new_page()
    page.goto(f"{live.base_url}/admin")
    page.fill("#login-username", "alice")
    page.fill("#login-password", PASSWORD)
    page.click("button[type=submit]")
    expect(page.get_by_test_id("username")).to_have_text("alice")
    page.goto(f"{live.base_url}/admin#/participant/{pid}")
    expect(page.locator("#hidden-trajectories")).to_contain_text(str(episode))
    expect(page.get_by_test_id("interactions")).to_contain_text("left the tab")
    page.goto(f"{live.base_url}/admin#/study/{live.study_id}/recruitment")
    expect(page.locator("#rec-state")).to_have_text("open")
    expect(page.locator("#rec-link")).to_contain_text("/r/")
    expect(page.get_by_test_id("rec-status")).to_contain_text("screened out")
    assert_accessible(page, "recruitment panel")
    admin.close()
