"""Many simultaneous requests on a small thread pool: none waits out the busy timeout.

A request's unit of work spans several thread hops and, on SQLite, holds the one write
lock from its first query. Requests that queued for that lock used to occupy every pool
thread, so the holder never got a thread for its next hop: the server stalled until
SQLite's 15-s busy timeout and answered 500 (measured: 60 simultaneous state requests
on the default 40 threads, 14 failures after 15.7 s). `deps.get_session` now lets at
most half the pool into units of work; the rest wait on the event loop.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import httpx
from tests.api.live import live_server


async def _state_requests(base_url: str, tokens: list[str], per_participant: int) -> list[int]:
    async def participant(token: str) -> list[int]:
        async with httpx.AsyncClient(base_url=base_url, timeout=60) as client:
            r = await client.get(f"/p/{token}", follow_redirects=False)
            assert r.status_code == 303, r.text
            answers = await asyncio.gather(
                *(client.get("/api/participant/state") for _ in range(per_participant))
            )
            return [a.status_code for a in answers]

    codes = await asyncio.gather(*(participant(t) for t in tokens))
    return [code for some in codes for code in some]


def test_more_simultaneous_requests_than_threads_all_succeed(db_url: str, tmp_path: Path) -> None:
    with live_server(
        db_url, tmp_path / "policies", participants=6, worker=False, request_threads=2
    ) as live:
        codes = asyncio.run(_state_requests(live.base_url, live.tokens, per_participant=4))
    assert codes == [200] * 24
