"""Dropping the live worlds of abandoned episodes, so that memory returns after sessions end.

A teleop episode's world stays in the hub while its socket is gone (a reload or reconnect
resumes it exactly). A participant who never comes back would hold it for the process's
life. Every stored step is already committed, so after ``live_episode_ttl_s`` without a
socket the world is dropped; a late return rebuilds it from the last stored state (the
path a server restart takes).
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import ctypes.util
import gc
import time

from lfd_study.api.ws.hub import Hub

SWEEP_INTERVAL_S = 1.0


def sweep(hub: Hub, ttl_s: float, unclaimed_since: dict[int, float], now: float) -> list[int]:
    """Evict the episodes no socket has held for `ttl_s`; returns their trajectory ids.

    `unclaimed_since` is the sweeper's memory of when each episode was first seen without a
    socket (updated in place).
    """
    held = {conn.live.trajectory_id for conn in hub.connections.values() if conn.live is not None}
    evicted = []
    for trajectory_id in list(hub.episodes):
        if trajectory_id in held:
            unclaimed_since.pop(trajectory_id, None)
            continue
        since = unclaimed_since.setdefault(trajectory_id, now)
        if now - since >= ttl_s:
            del hub.episodes[trajectory_id]
            evicted.append(trajectory_id)
    for trajectory_id in list(unclaimed_since):
        if trajectory_id not in hub.episodes:
            del unclaimed_since[trajectory_id]
    return evicted


def return_memory() -> None:
    """Collect the evicted worlds' cycles and hand freed heap pages back to the OS.

    glibc keeps freed memory in the process for reuse; without `malloc_trim` the RSS of a
    server that once held forty sessions would stay at its peak. Elsewhere a no-op.
    """
    gc.collect()
    with contextlib.suppress(OSError, AttributeError, TypeError):
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.malloc_trim(0)


async def evict_abandoned_episodes(hub: Hub, ttl_s: float) -> None:
    """Run :func:`sweep` once a second (or once per TTL when shorter) for the app's life;
    when the last live world is gone, give its memory back (off the event loop)."""
    unclaimed_since: dict[int, float] = {}
    while True:
        await asyncio.sleep(min(SWEEP_INTERVAL_S, ttl_s))
        if sweep(hub, ttl_s, unclaimed_since, time.monotonic()) and not hub.episodes:
            await asyncio.to_thread(return_memory)
