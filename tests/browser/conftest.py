from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, sync_playwright

from api.live import FRONTEND_DIST, LiveServer, live_server

CHROMIUM = os.environ.get("LFD_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
DIST = FRONTEND_DIST


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    """Chromium for one test module: Playwright's sync API keeps an event loop running
    while it is open, which a later module's `asyncio.run` would trip over."""
    if not Path(CHROMIUM).exists():
        # A failure, not a skip: a suite that passes without its browser tests would hide
        # every regression a participant meets. `make test` installs Chromium where it can.
        pytest.fail(
            "the browser tests need Chromium: `sudo apt-get install chromium`, or set "
            "LFD_CHROMIUM=/path/to/chromium (`make test` installs it when run as root)"
        )
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def browser_server(sqlite_url: str, policy_dir: Path) -> Iterator[LiveServer]:
    assert (DIST / "index.html").is_file(), (
        "build the frontend first: cd frontend && npm ci && npm run build"
    )
    with live_server(sqlite_url, policy_dir, participants=2) as live:
        yield live
