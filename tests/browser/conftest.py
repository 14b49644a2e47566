from __future__ import annotations

import shutil
import sqlite3
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, sync_playwright

from api.live import REPO_ROOT, LiveServer, live_server

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
DIST = REPO_ROOT / "frontend" / "dist"


@pytest.fixture(scope="session")
def browser() -> Iterator[Browser]:
    if not Path(CHROMIUM).exists() and shutil.which("chromium") is None:
        pytest.skip("Debian's chromium is not installed (.ci/run installs it)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def browser_server(sqlite_template: Path, tmp_path: Path) -> Iterator[LiveServer]:
    assert (DIST / "index.html").is_file(), (
        "build the frontend first: cd frontend && npm ci && npm run build"
    )
    db = tmp_path / "study.sqlite3"
    with sqlite3.connect(sqlite_template) as src, sqlite3.connect(db) as dst:
        src.backup(dst)
    policies = tmp_path / "policies"
    policies.mkdir()
    with live_server(f"sqlite:///{db}", policies, participants=2) as live:
        yield live
