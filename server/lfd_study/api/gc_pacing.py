"""Cyclic garbage collection paced by the event loop, so that it never runs inside a step.

CPython starts a collection from whichever thread happens to allocate when a generation's
counter passes its threshold: in this server, often the database thread in the middle of
an ORM flush, or the event loop between receiving a teleop command and sending its frame.
Either way the event loop is stopped for the collection. Measured with `bench_ws.py` (10
sessions, 20 s runs on this project's 2-core machine): with automatic collection off and
the commit interval stretched to 1 s the p99 server time (command received to frame sent)
was 0.65 ms, against 2.9 ms with only the interval stretched. The interval must stay at
100–250 ms (RELIABILITY.md), so the collector is what we move; with the pacer, the
database thread's lower priority (`app._yield_to_the_event_loop`) and the cached protocol
parse, three runs gave 2.2, 0.55 and 2.0 ms (the first landing: 4.7–5.5 ms).

`GcPacer` turns automatic collection off and runs the collection CPython would have run,
by the same thresholds, from a task of its own every `interval_s`. Such a task runs
between the loop's other callbacks, never within a step's handler; a command that arrives
during a collection waits in the socket's buffer, which the client-side round trip (also
measured by the benchmark) includes. Memory stays bounded as before: collections are due
by the same counts, only at most `interval_s` later.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc


def collect_if_due() -> int | None:
    """Collect the oldest generation whose counter is over its threshold; which, or None."""
    thresholds = gc.get_threshold()
    counts = gc.get_count()
    for generation in (2, 1, 0):
        if thresholds[generation] and counts[generation] > thresholds[generation]:
            gc.collect(generation)
            return generation
    return None


class GcPacer:
    """Owns the process's cyclic collector while started (one per app lifespan)."""

    def __init__(self, interval_s: float = 0.01) -> None:
        if interval_s <= 0:
            raise ValueError("interval_s must be positive")
        self.interval_s = interval_s
        self._task: asyncio.Task[None] | None = None
        self._was_enabled = False

    @property
    def running(self) -> bool:
        return self._task is not None

    def start(self) -> None:
        if self._task is not None:
            return
        self._was_enabled = gc.isenabled()
        gc.disable()
        self._task = asyncio.get_running_loop().create_task(self._run(), name="gc-pacer")

    async def stop(self) -> None:
        task, self._task = self._task, None
        if task is None:
            return
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        if self._was_enabled:
            gc.enable()
        collect_if_due()

    async def _run(self) -> None:
        while True:
            await asyncio.sleep(self.interval_s)
            collect_if_due()
