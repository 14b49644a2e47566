"""`Annotated` dependencies of the routes: settings, the request's unit of work, the app's
services, and the participant derived from their cookie."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import Depends, Request
from fastapi.concurrency import contextmanager_in_threadpool
from sqlalchemy.orm import Session

from lfd_study.api.services import AppServices, services_of
from lfd_study.api.settings import ApiSettings
from lfd_study.db.engine import POOL_CONNECTIONS, read_only_unit_of_work, unit_of_work
from lfd_study.db.models import Participant
from lfd_study.study.enrolment import participant_for_token
from lfd_study.study.errors import NotAuthenticated, NotFound


def get_settings(request: Request) -> ApiSettings:
    settings: ApiSettings = request.app.state.settings
    return settings


def get_services(request: Request) -> AppServices:
    return services_of(request.app)


#: Pooled connections kept for units of work that run outside the gate on request threads
#: (`/readyz`, a `/metrics` scrape).
UNGATED_CONNECTIONS = 2


def gate_size(request_threads: int, lane_connections: int) -> int:
    """How many requests may be inside a unit of work at once.

    A request's unit of work spans several thread hops (each dependency, the handler; its
    exit runs on a thread outside the pool, as FastAPI runs any dependency's exit) and
    holds a pooled connection from its first query, on SQLite the one write lock too.
    Requests that waited for a connection or the lock used to do so on pool threads; once
    they filled the pool, the holders got no thread for their next hop and nothing moved
    until a timeout: 60 simultaneous `GET /api/participant/state` stalled 15.7 s (the busy
    timeout) and 14 answered 500; 120 previews, 30 s (the pool's) and 106 failed. So at
    most half the threads may be inside units of work, and never more than the pool has
    connections beside the database lanes' (`db.lanes`) and the ungated probes'; the
    others wait on the event loop, holding nothing (`tests/api/test_request_threads.py`).
    """
    spare = POOL_CONNECTIONS - lane_connections - UNGATED_CONNECTIONS
    return max(1, min(request_threads // 2, spare))


async def get_session(request: Request) -> AsyncIterator[Session]:
    """One transaction per request: committed when the handler returns, rolled back on error.

    Services never commit. The dependency has ``scope="function"``: its exit (the commit)
    runs when the handler returns, *before* the response is sent — FastAPI's default would
    commit after sending, acknowledging a write that might still fail. It is entered
    through the app's gate (`gate_size`), on the event loop, before it takes a thread.
    """
    services = services_of(request.app)
    async with (
        services.db_gate,
        contextmanager_in_threadpool(unit_of_work(services.session_factory)) as session,
    ):
        yield session


async def get_read_session(request: Request) -> AsyncIterator[Session]:
    """A read-only transaction for a request that only reads, always rolled back.

    On SQLite it reads its WAL snapshot beside the writer thread instead of taking the one
    write lock (`db.engine.read_only_unit_of_work`), so a slow read (a pile's preview draws
    it: 7-30 ms) does not hold every socket's group commit. Only for handlers whose every
    call is a read: anything written in it is discarded. It still holds a pooled
    connection across its hops, so it goes through the same gate as `get_session`.
    """
    services = services_of(request.app)
    async with (
        services.db_gate,
        contextmanager_in_threadpool(read_only_unit_of_work(services.session_factory)) as session,
    ):
        yield session


SettingsDep = Annotated[ApiSettings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session, scope="function")]
ReadSessionDep = Annotated[Session, Depends(get_read_session, scope="function")]
ServicesDep = Annotated[AppServices, Depends(get_services)]


def _participant_of(request: Request, session: Session, settings: ApiSettings) -> Participant:
    token = request.cookies.get(settings.cookie_name)
    if not token:
        raise NotAuthenticated("open your participant link to continue", 401)
    try:
        return participant_for_token(session, token)
    except NotFound:
        raise NotAuthenticated("this participant link is not valid; open it again", 401) from None


def get_current_participant(
    request: Request, session: SessionDep, settings: SettingsDep
) -> Participant:
    return _participant_of(request, session, settings)


def get_reading_participant(
    request: Request, session: ReadSessionDep, settings: SettingsDep
) -> Participant:
    """`get_current_participant` in the request's read-only transaction."""
    return _participant_of(request, session, settings)


CurrentParticipant = Annotated[Participant, Depends(get_current_participant)]
ReadingParticipant = Annotated[Participant, Depends(get_reading_participant)]
