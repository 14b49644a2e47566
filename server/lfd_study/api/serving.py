"""How the product runs its ASGI server: one uvicorn configuration for the CLI and the tests.

Two of its settings are security decisions rather than tuning:

- Forwarded headers: uvicorn believes ``X-Forwarded-For`` from 127.0.0.1 by default, so
  any local client (or a proxy-less deployment's own host) could pick the address that the
  per-address login limit counts. Here they are believed only from the proxies listed in
  ``LFD_TRUSTED_PROXIES``; with none listed, the socket's peer address is the client.
- The WebSocket size bound sits above the app's own, so an oversize message gets the app's
  clear error first rather than a bare protocol close.
"""

from __future__ import annotations

import socket
from typing import Any

import uvicorn

from lfd_study.api.settings import ApiSettings

#: The interpreter's thread switch interval for the web process (`sys.setswitchinterval`).
#: Database commits run on worker threads. A step's every call into C (torch, chipmunk
#: through cffi, OpenCV) releases the GIL, and when one of those threads takes it the step
#: waits up to a switch interval to get it back: the default 5 ms, and still 0.5 ms, made a
#: robot step's p99 10–12 ms (benchmarks/bench_ws.py --intervention, 10 sessions, load ~1).
#: With the traced forward pass: 0.5 ms 7.6–8.2 ms, 0.05 ms 3.9–5.0 ms, 0.02 ms 3.9–4.8 ms.
#: The price, past capacity only: docs/operations.md. `benchmarks/bench_commit.py` runs the
#: write path under it too.
SWITCH_INTERVAL_S = 0.00002


def uvicorn_config(
    app: Any, settings: ApiSettings, host: str, port: int, **extra: Any
) -> uvicorn.Config:
    trusted = ",".join(settings.trusted_proxies)
    options: dict[str, Any] = {
        "host": host,
        "port": port,
        "log_config": None,
        "ws_max_size": 1 << 20,
        "ws_ping_interval": 10,
        # No permessage-deflate: a step's frame is a ~90-byte binary message, and deflating
        # every one cost the event loop ~7 % of its time at 40 sessions; off, the 10-session
        # round trip's p99 fell from 5.3-5.9 ms to 3.7-4.5 ms (benchmarks/bench_ws.py).
        "ws_per_message_deflate": False,
        "timeout_graceful_shutdown": 5,
        "proxy_headers": bool(trusted),
        "forwarded_allow_ips": trusted or "",
    }
    options.update(extra)
    return uvicorn.Config(app, **options)


class StudyServer(uvicorn.Server):
    """uvicorn, telling the app when a graceful shutdown begins.

    uvicorn waits for open responses before it runs the app's lifespan shutdown; the
    participants' event streams (`api.participant.events`) never finish by themselves, so
    without this they would hold every restart for the whole graceful timeout. Here they are
    ended first (the browsers reopen them on the next server), then uvicorn goes on as usual.
    """

    def __init__(self, config: uvicorn.Config, app: Any) -> None:
        super().__init__(config)
        self._app = app

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        services = getattr(self._app.state, "services", None)
        if services is not None:
            services.watch.end_streams()
        await super().shutdown(sockets)


def study_server(
    app: Any, settings: ApiSettings, host: str, port: int, **extra: Any
) -> StudyServer:
    """The product's server for `app`: `uvicorn_config` and `StudyServer` together."""
    return StudyServer(uvicorn_config(app, settings, host, port, **extra), app)
