"""Serve the built frontend (`frontend/dist`) under `/app/`; every app route gets index.html.

The browser app is a single page: the server, not the URL, decides what it shows, so a
stale or hand-edited URL under /app/ still lands on the participant's current page.
"""

from __future__ import annotations

import functools
import struct
from pathlib import Path

import cv2
import numpy as np
from fastapi import FastAPI
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles

_MISSING = """<!doctype html><meta charset="utf-8"><title>lfd-study</title>
<p>The frontend is not built. Run <code>make frontend</code> (or
<code>cd frontend &amp;&amp; npm ci &amp;&amp; npm run build</code>).</p>"""


def mount_frontend(app: FastAPI, dist: Path) -> None:
    assets = dist / "assets"
    if assets.is_dir():
        app.mount("/app/assets", StaticFiles(directory=assets), name="assets")
    index = dist / "index.html"

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> Response:
        return Response(
            favicon_ico(),
            media_type="image/x-icon",
            headers={"Cache-Control": "public, max-age=86400"},
        )

    @app.get("/", include_in_schema=False)
    def root() -> RedirectResponse:
        return RedirectResponse("/app/", status_code=307)

    @app.get("/app/{rest:path}", include_in_schema=False, response_model=None)
    def spa(rest: str) -> FileResponse | HTMLResponse:
        if not index.is_file():
            return HTMLResponse(_MISSING, status_code=503)
        return FileResponse(index, headers={"Cache-Control": "no-cache"})


@functools.cache
def favicon_ico(size: int = 32) -> bytes:
    """The tab icon: a red object beside a grey one, the task's colours, as a PNG-in-ICO.

    Drawn rather than shipped so the package carries no binary asset; browsers ask for
    `/favicon.ico` on every page, and a 404 there fills the server's log.
    """
    image = np.full((size, size, 4), 0, np.uint8)
    cv2.circle(image, (size // 3, size // 2), size // 4, (150, 150, 150, 255), -1, cv2.LINE_AA)
    cv2.circle(image, (2 * size // 3, size // 2), size // 4, (40, 40, 200, 255), -1, cv2.LINE_AA)
    ok, png = cv2.imencode(".png", image)
    if not ok:  # pragma: no cover - encoding a fixed image cannot fail
        raise RuntimeError("could not encode the favicon")
    data = png.tobytes()
    header = struct.pack("<HHH", 0, 1, 1)
    entry = struct.pack("<BBBBHHII", size, size, 0, 0, 1, 32, len(data), 6 + 16)
    return header + entry + data
