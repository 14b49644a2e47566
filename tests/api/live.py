"""A real server for API and browser tests: uvicorn on a free loopback port, a migrated
database, a pilot study with enrolled participants, and an in-process training worker."""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import uvicorn
from sqlalchemy.orm import Session, sessionmaker
from tests.conftest import http_client

from lfd_study.api.app import create_app
from lfd_study.api.serving import study_server
from lfd_study.api.settings import ApiSettings
from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
from lfd_study.study.enrolment import create_study, enrol
from lfd_study.study.protocol import load_protocol
from lfd_study.study.training.registry import load_backend
from lfd_study.study.worker import WorkerContext, background_worker

REPO_ROOT = Path(__file__).resolve().parents[2]
PILOT = REPO_ROOT / "study_protocols" / "pilot.yaml"
FRONTEND_DIST = REPO_ROOT / "frontend" / "dist"


@dataclass
class LiveServer:
    base_url: str
    ws_url: str
    tokens: list[str]
    factory: sessionmaker[Session]
    study_id: int
    stop: Callable[[], None]
    restart: Callable[[], None]
    #: Every client `client` made, closed with the server (their pooled sockets otherwise
    #: linger until a garbage collection finds them: a ResourceWarning each).
    clients: list[httpx.Client] = field(default_factory=list)

    def client(self, token: str | None = None) -> httpx.Client:
        """An HTTP client that opened participant link `token` (cookie set), or none."""
        c = http_client(self.base_url)
        self.clients.append(c)
        if token is not None:
            r = c.get(f"/p/{token}", follow_redirects=False)
            assert r.status_code == 303, r.text
        return c


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def start_uvicorn(app: Any, port: int, **options: Any) -> tuple[uvicorn.Server, threading.Thread]:
    """uvicorn serving `app` on 127.0.0.1:`port` from a daemon thread, once it is up.

    The configuration is the product's (`api.serving`), built from the app's own settings,
    so the tests meet the same forwarded-header and WebSocket limits as `lfd-study serve`.
    """
    server = study_server(
        app, app.state.settings, "127.0.0.1", port, log_level="warning", lifespan="on", **options
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the test server did not start")
        time.sleep(0.02)
    return server, thread


def stop_uvicorn(server: uvicorn.Server, thread: threading.Thread) -> None:
    """Shut down as SIGTERM would (graceful: in-flight work is committed)."""
    server.should_exit = True
    thread.join(timeout=15)


@contextlib.contextmanager
def live_server(
    db_url: str,
    policy_dir: Path,
    *,
    participants: int = 2,
    protocol: Path = PILOT,
    worker: bool = True,
    frontend_dist: Path | None = None,
    **settings_overrides: Any,
) -> Iterator[LiveServer]:
    eng = make_engine(db_url)
    factory = make_session_factory(eng)
    proto, source = load_protocol(protocol)
    with unit_of_work(factory) as s:
        study = create_study(s, proto, source, name="test")
        s.flush()
        tokens = [e.token for e in enrol(s, study.id, participants)]
        study_id = study.id
    port = free_port()
    settings = ApiSettings(
        database_url=db_url,
        learning_backend="feature_ridge",
        policy_dir=policy_dir,
        frontend_dist=frontend_dist or FRONTEND_DIST,
        commit_interval_s=0.1,
        **settings_overrides,
    )
    running: dict[str, tuple[uvicorn.Server, threading.Thread]] = {}

    def start() -> None:
        running["server"] = start_uvicorn(create_app(settings), port)

    start()
    ctx = WorkerContext(factory, load_backend("feature_ridge"), policy_dir)
    stack = contextlib.ExitStack()
    if worker:
        stack.enter_context(background_worker(ctx, poll_s=0.05))

    def stop() -> None:
        """Shut the server down as SIGTERM would (graceful: in-flight work is committed)."""
        if "server" in running:
            stop_uvicorn(*running.pop("server"))

    def restart() -> None:
        """A server restart on the same port and database (clients reconnect by themselves)."""
        stop()
        start()

    live = LiveServer(
        f"http://127.0.0.1:{port}",
        f"ws://127.0.0.1:{port}/ws/teleop",
        tokens,
        factory,
        study_id,
        stop,
        restart,
    )
    try:
        with stack:
            yield live
    finally:
        for c in live.clients:
            c.close()
        stop()
        eng.dispose()
