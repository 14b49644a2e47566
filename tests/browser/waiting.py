"""Waiting on page state without `eval` in the page.

Playwright's `wait_for_function` compiles its predicate inside the page, which the app's
Content-Security-Policy (no 'unsafe-eval') forbids, as it should. The browser tests run
under the real policy, so they poll through `page.evaluate` instead (a DevTools
evaluation, which the page's policy does not govern).
"""

from __future__ import annotations

import time

from playwright.sync_api import Page


def wait_for_js(page: Page, expression: str, timeout: float = 30_000) -> None:
    """Poll the JavaScript `expression` (or `() => ...` function) until it is truthy."""
    deadline = time.monotonic() + timeout / 1000
    while True:
        if page.evaluate(expression):
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"still false after {timeout / 1000:.0f} s: {expression}")
        page.wait_for_timeout(50)


def csp_violations(page: Page) -> list[str]:
    """Collect the page's Content-Security-Policy refusals (Chromium logs each as an error).

    The list fills as the page runs; a test asserts it is empty at the end, so that a
    frontend change that needs an inline script, an `eval` or a foreign origin fails here
    rather than in a participant's browser.
    """
    seen: list[str] = []

    def on_console(message: object) -> None:
        text = str(getattr(message, "text", ""))
        if "Content Security Policy" in text:
            seen.append(text)

    page.on("console", on_console)
    return seen
