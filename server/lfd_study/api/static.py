"""Serve the built frontend (`frontend/dist`) under `/app/`; every app route gets index.html.

The browser app is a single page: the server, not the URL, decides what it shows, so a
stale or hand-edited URL under /app/ still lands on the participant's current page.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

_MISSING = """<!doctype html><meta charset="utf-8"><title>lfd-study</title>
<p>The frontend is not built. Run <code>make frontend</code> (or
<code>cd frontend &amp;&amp; npm ci &amp;&amp; npm run build</code>).</p>"""


def mount_frontend(app: FastAPI, dist: Path) -> None:
    assets = dist / "assets"
    if assets.is_dir():
        app.mount("/app/assets", StaticFiles(directory=assets), name="assets")
    index = dist / "index.html"

    @app.get("/", include_in_schema=False)
    def root() -> RedirectResponse:
        return RedirectResponse("/app/", status_code=307)

    @app.get("/app/{rest:path}", include_in_schema=False, response_model=None)
    def spa(rest: str) -> FileResponse | HTMLResponse:
        if not index.is_file():
            return HTMLResponse(_MISSING, status_code=503)
        return FileResponse(index, headers={"Cache-Control": "no-cache"})
