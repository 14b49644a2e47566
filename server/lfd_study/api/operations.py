"""The operator's endpoints: `/healthz`, `/readyz` and `/metrics` (Prometheus).

- ``/healthz`` (liveness): the process answers. Nothing else is checked, so an orchestrator
  does not restart a server whose database is briefly away.
- ``/readyz`` (readiness): the database answers a query and the server is not shutting
  down; 503 otherwise, so a proxy stops routing new participants here.
- ``/metrics``: the figures of :mod:`lfd_study.api.metrics`. They hold no personal data, but
  they tell how many participants are live and how the study's jobs stand, so they are
  not public: a scraper sends ``Authorization: Bearer $LFD_METRICS_TOKEN``; with no token
  configured only a loopback client that came through no proxy (no ``Forwarded`` or
  ``X-Forwarded-For`` header) is answered — a reverse proxy on the same host would
  otherwise make every visitor look local. Anyone else gets 404, as for a missing page.

None of them is in the OpenAPI schema: they are for operators' tools, not the browser.
"""

from __future__ import annotations

import hmac
import ipaddress

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from sqlalchemy import text

from lfd_study.api.deps import ServicesDep, SettingsDep
from lfd_study.api.metrics import CONTENT_TYPE
from lfd_study.api.settings import ApiSettings
from lfd_study.db.engine import read_only_unit_of_work
from lfd_study.study.errors import NotFound

operations_router = APIRouter(include_in_schema=False)


@operations_router.get("/healthz")
def healthz() -> dict[str, str]:
    return {"status": "ok"}


@operations_router.get("/readyz")
def readyz(request: Request, services: ServicesDep) -> JSONResponse:
    if not getattr(request.app.state, "ready", False):
        return JSONResponse({"status": "shutting down"}, status_code=503)
    try:
        # A read: on SQLite it does not queue for the write lock behind the live sockets'
        # commits (a probe that waited out the busy timeout would report a busy server dead).
        with read_only_unit_of_work(services.session_factory) as s:
            s.execute(text("SELECT 1"))
    except Exception as exc:  # any database failure means "not ready", with the reason
        return JSONResponse(
            {"status": "database unavailable", "detail": type(exc).__name__}, status_code=503
        )
    return JSONResponse({"status": "ready"})


def may_scrape(request: Request, settings: ApiSettings) -> bool:
    """The rule of the module docstring: the bearer token, else a direct loopback client."""
    if settings.metrics_token:
        sent = request.headers.get("authorization", "")
        expected = f"Bearer {settings.metrics_token}"
        return hmac.compare_digest(sent.encode(), expected.encode())
    if "forwarded" in request.headers or "x-forwarded-for" in request.headers:
        return False
    host = request.client.host if request.client else ""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@operations_router.get("/metrics")
def metrics(request: Request, services: ServicesDep, settings: SettingsDep) -> Response:
    if not may_scrape(request, settings):
        raise NotFound("not found")
    return Response(services.metrics.exposition(), media_type=CONTENT_TYPE)
