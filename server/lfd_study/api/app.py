"""The FastAPI app factory. Everything stateful (database engine, the hub of live teleop
sockets, the rollout runtime: :class:`~lfd_study.api.services.AppServices`) is made in the
lifespan from the settings passed in: no import-time globals, so tests can run several apps
side by side."""

from __future__ import annotations

import asyncio
import contextlib
import functools
import gc
import os
import threading
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

from fastapi import FastAPI

from lfd_study.api.admin import admin_router
from lfd_study.api.errors import install_error_handlers
from lfd_study.api.gc_pacing import GcPacer
from lfd_study.api.http_headers import SecurityHeaders
from lfd_study.api.limits import BodyLimit
from lfd_study.api.participant import remote, views
from lfd_study.api.services import AppServices, make_rollout_runtime
from lfd_study.api.settings import ApiSettings
from lfd_study.api.static import mount_frontend
from lfd_study.api.ws import endpoint
from lfd_study.api.ws.connection import Hub
from lfd_study.api.ws.step_store import StudyTeleopStore
from lfd_study.db.engine import make_engine, make_session_factory, unit_of_work
from lfd_study.study.teleop import recover_interrupted

T = TypeVar("T")


#: How much nicer than the event loop the database thread runs (Linux: a per-thread nice).
DB_THREAD_NICENESS = 5


def _yield_to_the_event_loop() -> None:
    """Lower the database thread's CPU priority below the event loop's.

    On a machine with as few cores as this project's, the database thread, the event loop
    and the participants' browsers (or a benchmark's clients) are often runnable at once,
    and the scheduler then preempts one of them for a time slice of several milliseconds.
    The event loop's work is the per-step path; the database thread's is a batch commit
    that may as well finish a few milliseconds later. Best effort: where per-thread
    priorities do not exist or may not be changed, nothing changes.
    """
    with contextlib.suppress(AttributeError, OSError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), DB_THREAD_NICENESS)


def create_app(settings: ApiSettings) -> FastAPI:
    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        db_engine = make_engine(settings.database_url)
        session_factory = make_session_factory(db_engine)
        # The sockets' database work (step batches, episode start and end) runs off the
        # event loop on one thread: writes are serialised by the database anyway, and one
        # writer thread competes less with the loop for the interpreter than several would.
        executor = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="lfd-db", initializer=_yield_to_the_event_loop
        )
        loop = asyncio.get_running_loop()

        async def run_sync(fn: Callable[..., T], *args: Any) -> T:
            return await loop.run_in_executor(executor, functools.partial(fn, *args))

        # Trajectories still recording were cut off by a crash: the engine marks them
        # incomplete (their acknowledged steps stay) and the slot restarts afresh.
        with unit_of_work(session_factory) as s:
            recover_interrupted(s)
        app.state.services = AppServices(
            db_engine=db_engine,
            session_factory=session_factory,
            run_sync=run_sync,
            hub=Hub(),
            teleop_store=StudyTeleopStore(session_factory),
            runtime=make_rollout_runtime(settings.learning_backend),
        )
        # Everything imported so far (torch, numpy, SQLAlchemy...) lives for the whole
        # process; keeping it out of the cyclic collector's scans avoids full collections
        # of hundreds of milliseconds that would stall every live teleoperation socket.
        gc.collect()
        gc.freeze()
        gc_pacer = GcPacer()
        gc_pacer.start()
        try:
            yield
        finally:
            await app.state.services.hub.close_all(1012)
            await gc_pacer.stop()
            executor.shutdown(wait=True)
            db_engine.dispose()

    app = FastAPI(
        title="lfd-study",
        version="1",
        lifespan=lifespan,
        docs_url="/api/docs",
        redoc_url=None,
        openapi_url="/api/openapi.json",
    )
    app.state.settings = settings
    app.add_middleware(BodyLimit)
    app.add_middleware(SecurityHeaders)
    install_error_handlers(app)
    app.include_router(views.link_router)
    app.include_router(views.router)
    app.include_router(remote.link_router)
    app.include_router(remote.router)
    app.include_router(endpoint.router)
    app.include_router(admin_router)
    mount_frontend(app, settings.frontend_dist)
    return app
