"""axe-core's WCAG 2.1 A/AA scan of the page shown, in the browser tests.

The page's Content-Security-Policy forbids inline scripts, so axe is not added as a script
tag: its source is evaluated through DevTools (`page.evaluate`), which the policy does not
govern, as `wait_for_js` does. axe finds what a machine can find (contrast, names, roles);
what it cannot see is tested beside it (announcements, focus, the frame bar's text).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Any

from playwright.sync_api import Page

from api.live import REPO_ROOT

AXE = REPO_ROOT / "frontend" / "node_modules" / "axe-core" / "axe.min.js"
WCAG21_AA = ["wcag2a", "wcag2aa", "wcag21a", "wcag21aa"]


@cache
def _source(path: Path = AXE) -> str:
    assert path.is_file(), f"axe-core is missing: cd frontend && npm ci ({path})"
    return path.read_text()


def axe_violations(page: Page) -> list[dict[str, Any]]:
    """The WCAG 2.1 AA violations axe finds on the page as it is now."""
    if not page.evaluate("typeof window.axe === 'object'"):
        page.evaluate(_source())
    found: list[dict[str, Any]] = page.evaluate(
        """(tags) => axe.run(document, {runOnly: {type: 'tag', values: tags}}).then(r =>
            r.violations.map(v => ({id: v.id, impact: v.impact, help: v.help,
              nodes: v.nodes.slice(0, 5).map(n => n.target.join(' '))})))""",
        WCAG21_AA,
    )
    return found


def assert_accessible(page: Page, where: str) -> None:
    violations = axe_violations(page)
    assert violations == [], f"{where}: {violations}"
