"""Many simultaneous requests on a small thread pool: none waits out a timeout.

A request's unit of work spans several thread hops and holds a pooled connection (on
SQLite the one write lock too) from its first query. Requests that queued for a
connection or the lock used to occupy every pool thread, so the holders never got a
thread for their next hop: the server stalled until SQLite's 15-s busy timeout or the
pool's 30-s timeout and answered 500 (measured: 60 simultaneous state requests on the
default 40 threads, 14 failures after 15.7 s; 120 previews, 106 failures). `deps.gate_size`
now bounds the requests inside units of work; the rest wait on the event loop.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import httpx
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute
from tests.api.bots import to_teleop
from tests.api.live import live_server

from lfd_study.api.app import create_app
from lfd_study.api.deps import gate_size, get_read_session, get_session
from lfd_study.api.settings import ApiSettings
from lfd_study.db.engine import POOL_CONNECTIONS


async def _burst(base_url: str, cookies: list[httpx.Cookies], each: int, path: str) -> list[int]:
    async def participant(jar: httpx.Cookies) -> list[int]:
        async with httpx.AsyncClient(base_url=base_url, timeout=60, cookies=jar) as client:
            answers = await asyncio.gather(*(client.get(path) for _ in range(each)))
            return [a.status_code for a in answers]

    codes = await asyncio.gather(*(participant(jar) for jar in cookies))
    return [code for some in codes for code in some]


def test_more_simultaneous_requests_than_threads_all_succeed(db_url: str, tmp_path: Path) -> None:
    with live_server(
        db_url, tmp_path / "policies", participants=6, worker=False, request_threads=2
    ) as live:
        jars = []
        for token in live.tokens:
            c = live.client(token)
            jars.append(c.cookies)
            c.close()
        codes = asyncio.run(_burst(live.base_url, jars, 4, "/api/participant/state"))
        assert codes == [200] * 24
        teleop = []  # read-only units of work hold connections too: the same gate
        for token in live.tokens:
            c = to_teleop(live, token)
            teleop.append(c.cookies)
            c.close()
        codes = asyncio.run(_burst(live.base_url, teleop, 4, "/api/participant/teleop/preview"))
        assert codes == [200] * 24


def test_the_gate_leaves_threads_and_connections_for_the_holders() -> None:
    assert gate_size(40, lane_connections=1) == POOL_CONNECTIONS - 1 - 2  # SQLite
    assert gate_size(40, lane_connections=5) == POOL_CONNECTIONS - 5 - 2  # PostgreSQL
    assert gate_size(10, lane_connections=1) == 5  # half the threads
    assert gate_size(2, lane_connections=15) == 1


def _calls(dependant: Dependant) -> list[object]:
    return [dependant.call, *(c for d in dependant.dependencies for c in _calls(d))]


def test_no_route_takes_two_units_of_work() -> None:
    """Each takes a slot of the gate: a route holding one while waiting for another could
    deadlock with others doing the same."""
    app = create_app(ApiSettings(database_url="sqlite:///unused.sqlite3"))
    for route in app.routes:
        if isinstance(route, APIRoute):
            calls = _calls(route.dependant)
            assert not (get_session in calls and get_read_session in calls), route.path
