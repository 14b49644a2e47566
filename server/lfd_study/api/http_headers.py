"""Security and caching headers for every HTTP response, set in one place.

Routes used to add their own (the dashboard page had X-Frame-Options, the participant app
had none), so whichever page a new route served decided what a browser was allowed to do
with it. One ASGI middleware now gives every response the same floor:

- ``Content-Security-Policy``: scripts, styles, fonts and sockets from this origin only,
  images also as ``data:``/``blob:`` (the dashboard's QR codes and figures), no plugins,
  no ``<base>`` rewriting, and ``frame-ancestors 'none'`` so no other site can frame a
  participant page and overlay its controls (clickjacking).
- ``X-Frame-Options: DENY`` for browsers that predate frame-ancestors.
- ``X-Content-Type-Options: nosniff``: an uploaded protocol or an export is never sniffed
  into HTML or script.
- ``Referrer-Policy: no-referrer``: participant links carry a secret token in their path.
- ``Cache-Control: no-store`` on every ``/api/`` response: the participant's state and the
  experimenter's progress must never come back from the browser's disk cache (Back and
  Forward used to show a finished page with a live "Begin").

A header a route sets itself wins (``setdefault``): the SVG figures keep their stricter
``script-src 'none'`` policy. The interactive API docs load their viewer from a CDN, so
they get no CSP (they are an experimenter's tool, not a participant page).
"""

from __future__ import annotations

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

CONTENT_SECURITY_POLICY = "; ".join(
    [
        "default-src 'self'",
        "script-src 'self'",
        "style-src 'self'",
        "img-src 'self' data: blob:",
        "font-src 'self'",
        "connect-src 'self'",
        "object-src 'none'",
        "base-uri 'none'",
        "form-action 'self'",
        "frame-ancestors 'none'",
    ]
)

BASE_HEADERS: tuple[tuple[str, str], ...] = (
    ("X-Content-Type-Options", "nosniff"),
    ("X-Frame-Options", "DENY"),
    ("Referrer-Policy", "no-referrer"),
)

#: Paths whose pages load third-party viewer code (FastAPI's Swagger UI).
_NO_CSP_PREFIXES = ("/api/docs",)


class SecurityHeaders:
    """Add the headers above to every HTTP response the wrapped app sends."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path: str = scope.get("path", "")
        extra = list(BASE_HEADERS)
        if not path.startswith(_NO_CSP_PREFIXES):
            extra.append(("Content-Security-Policy", CONTENT_SECURITY_POLICY))
        if path.startswith("/api/"):
            extra.append(("Cache-Control", "no-store"))

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                for name, value in extra:
                    headers.setdefault(name, value)
            await send(message)

        await self.app(scope, receive, send_with_headers)
