"""The FastAPI app factory. Everything stateful (database engine, the hub of live teleop
sockets, the rollout runtime: :class:`~lfd_study.api.services.AppServices`) is made in the
lifespan from the settings passed in: no import-time globals, so tests can run several apps
side by side."""

from __future__ import annotations

import asyncio
import contextlib
import gc
from collections.abc import AsyncIterator, Sequence

import anyio.to_thread
from fastapi import FastAPI

from lfd_study.api.admin import admin_router
from lfd_study.api.deps import gate_size
from lfd_study.api.errors import install_error_handlers
from lfd_study.api.gc_pacing import GcPacer
from lfd_study.api.http_headers import SecurityHeaders
from lfd_study.api.limits import BodyLimit
from lfd_study.api.live_episodes import evict_abandoned_episodes
from lfd_study.api.live_watch import LiveWatch
from lfd_study.api.logging_setup import RequestIds
from lfd_study.api.metrics import Metrics
from lfd_study.api.operations import operations_router
from lfd_study.api.participant import events, remote, views
from lfd_study.api.services import AppServices, make_rollout_runtime
from lfd_study.api.settings import ApiSettings
from lfd_study.api.static import mount_frontend
from lfd_study.api.ws import endpoint
from lfd_study.api.ws.group_commit import GroupCommitter
from lfd_study.api.ws.hub import Hub
from lfd_study.api.ws.step_store import StudyTeleopStore
from lfd_study.db.engine import is_sqlite, make_engine, make_session_factory, unit_of_work
from lfd_study.db.lanes import DatabaseLanes
from lfd_study.study.sessions import LiveState, live_states
from lfd_study.study.teleop import recover_interrupted


def create_app(settings: ApiSettings) -> FastAPI:
    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        db_engine = make_engine(settings.database_url)
        session_factory = make_session_factory(db_engine)
        # The sockets' database work runs off the event loop in two lanes sized to the
        # backend (one writer thread for SQLite): episodes' start and finish ahead of the
        # group commit that stores every session's steps once per tick.
        hub = Hub()
        metrics = Metrics(session_factory, lambda: len(hub.connections), lambda: len(hub.episodes))
        lanes = DatabaseLanes(single_writer=is_sqlite(db_engine), on_job=metrics.observe_lane)
        committer = GroupCommitter(
            session_factory,
            lanes.bulk,
            lanes.prepare,
            lanes.interactive,
            settings.commit_interval_s,
            metrics.observe_commit,
        )
        hub.observer = metrics
        # Trajectories still recording were cut off by a crash: the engine marks them
        # incomplete (their acknowledged steps stay) and the slot restarts afresh.
        with unit_of_work(session_factory) as s:
            recover_interrupted(s)

        def read_live_states(participant_ids: Sequence[int]) -> dict[int, LiveState]:
            with unit_of_work(session_factory) as s:
                return live_states(s, participant_ids)

        async def read_live(participant_ids: Sequence[int]) -> dict[int, LiveState]:
            return await lanes.interactive(read_live_states, participant_ids)

        watch = LiveWatch(hub, read_live)
        runtime = make_rollout_runtime(
            settings.learning_backend, session_factory, settings.policy_dir
        )
        app.state.services = AppServices(
            db_engine=db_engine,
            session_factory=session_factory,
            run_sync=lanes.interactive,
            lanes=lanes,
            hub=hub,
            watch=watch,
            committer=committer,
            teleop_store=StudyTeleopStore(session_factory, committer, runtime.learned),
            metrics=metrics,
            runtime=runtime,
            db_gate=asyncio.Semaphore(gate_size(settings.request_threads, lanes.connections)),
        )
        anyio.to_thread.current_default_thread_limiter().total_tokens = settings.request_threads
        committer.start()
        watch.start()
        # Everything imported so far (torch, numpy, SQLAlchemy...) lives for the whole
        # process; keeping it out of the cyclic collector's scans avoids full collections
        # of hundreds of milliseconds that would stall every live teleoperation socket.
        gc.collect()
        gc.freeze()
        gc_pacer = GcPacer()
        gc_pacer.start()
        evictor = asyncio.create_task(
            evict_abandoned_episodes(hub, settings.live_episode_ttl_s), name="lfd-evict"
        )
        app.state.ready = True
        try:
            yield
        finally:
            app.state.ready = False
            evictor.cancel()
            await watch.stop()
            await hub.close_all(1012)
            await committer.stop()  # after the sockets' last flushes
            await gc_pacer.stop()
            lanes.shutdown()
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
    app.add_middleware(RequestIds)
    install_error_handlers(app)
    app.include_router(operations_router)
    app.include_router(views.link_router)
    app.include_router(views.router)
    app.include_router(events.router)
    app.include_router(remote.link_router)
    app.include_router(remote.router)
    app.include_router(endpoint.router)
    app.include_router(admin_router)
    mount_frontend(app, settings.frontend_dist)
    return app
