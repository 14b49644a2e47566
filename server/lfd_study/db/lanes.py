"""Where the web process runs its blocking database calls: two lanes, sized to the backend.

The live sockets need two kinds of database work. *Bulk*: the group commit of every
session's pending steps, one transaction per tick (`api.ws.group_commit`). *Interactive*:
an episode's start and finish, a link token's lookup, each a short unit of work that a
participant is waiting on. Interactive work must never queue behind bulk work, or a
participant pressing "start" waits for every other session's flush (issue 14 measured
p50 520 ms from `start` to the first frame at 40 sessions with one shared queue).

- **SQLite** has one writer per file: two threads would only take turns on its lock, and
  SQLite's busy handler sleeps in steps of up to 100 ms while it waits (the writer threads
  of several servers on one file take turns on `db.writer_lock` instead). So one thread does
  all the work, and it takes the oldest interactive job before any bulk job: an
  interactive call waits for at most the one bulk job already running.
- **PostgreSQL** locks rows: interactive work runs on a small pool of threads beside the
  one bulk thread (within SQLAlchemy's default connection pool of five).

A third, *prepare*, thread does the CPU work a bulk job can do before it touches the
database (serialising a group's states), so that it does not hold the writer either.

The threads run at a lower CPU priority than the event loop (the per-step path), best
effort: see :func:`_yield_to_the_event_loop`.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import functools
import logging
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, TypeVar

from lfd_study.db.writer_lock import take_writer_lock_in_this_thread

T = TypeVar("T")
log = logging.getLogger(__name__)

#: How much nicer than the event loop the database threads run (Linux: a per-thread nice).
DB_THREAD_NICENESS = 5
#: Interactive threads beside the bulk thread on a backend with row locks.
POSTGRES_INTERACTIVE_THREADS = 4

_INTERACTIVE, _BULK = 0, 1
#: The longest a bulk job waits while interactive work keeps coming (two ticks' worth).
BULK_MAX_WAIT_S = 0.1


def _yield_to_the_event_loop() -> None:
    """Lower this thread's CPU priority below the event loop's.

    On a machine with as few cores as this project's, the database thread, the event loop
    and the participants' browsers (or a benchmark's clients) are often runnable at once,
    and the scheduler then preempts one of them for a time slice of several milliseconds.
    The event loop's work is the per-step path; a batch commit may as well finish a few
    milliseconds later. Where per-thread priorities do not exist, nothing changes.
    """
    with contextlib.suppress(AttributeError, OSError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), DB_THREAD_NICENESS)


_Job = tuple[Callable[[], Any], Future[Any], float, int]
#: What a lane reports of each job it ran: lane name, seconds queued, seconds running.
JobObserver = Callable[[str, float, float], None]
LANE_NAMES = ("interactive", "bulk")


def _ignore(lane: str, waited_s: float, ran_s: float) -> None:
    del lane, waited_s, ran_s


def _report(on_job: JobObserver, lane: int, queued: float, began: float) -> None:
    """Tell the observer; a failing observer is logged, never the writer thread's end."""
    try:
        on_job(LANE_NAMES[lane], began - queued, time.monotonic() - began)
    except Exception:
        log.warning("the database lanes' job observer failed", exc_info=True)


class _PriorityThread:
    """One thread that runs interactive jobs before bulk ones, FIFO within each, except that
    a bulk job waiting longer than `bulk_max_wait_s` goes next: a stream of interactive
    work (forty sessions' episodes) must not starve the group commit, behind which every
    socket's acknowledgements wait."""

    def __init__(
        self, name: str, bulk_max_wait_s: float = BULK_MAX_WAIT_S, on_job: JobObserver = _ignore
    ) -> None:
        self._lanes: tuple[collections.deque[_Job], collections.deque[_Job]]
        self._lanes = (collections.deque(), collections.deque())
        self._ready = threading.Condition()
        self._bulk_max_wait_s = bulk_max_wait_s
        self._on_job = on_job
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, lane: int, fn: Callable[[], T]) -> Future[T]:
        future: Future[T] = Future()
        with self._ready:
            self._lanes[lane].append((fn, future, time.monotonic(), lane))
            self._ready.notify()
        return future

    def _next(self) -> _Job | None:
        interactive, bulk = self._lanes
        with self._ready:
            while not interactive and not bulk:
                if self._stopping:
                    return None
                self._ready.wait()
            if bulk and (not interactive or time.monotonic() - bulk[0][2] > self._bulk_max_wait_s):
                return bulk.popleft()
            return interactive.popleft()

    def _run(self) -> None:
        _yield_to_the_event_loop()
        take_writer_lock_in_this_thread()
        while (job := self._next()) is not None:
            fn, future, queued, lane = job
            if not future.set_running_or_notify_cancel():
                continue
            began = time.monotonic()
            try:
                result, error = fn(), None
            except BaseException as exc:  # handed to the awaiting coroutine
                result, error = None, exc
            _report(self._on_job, lane, queued, began)  # before its caller runs on
            if error is None:
                future.set_result(result)
            else:
                future.set_exception(error)

    def shutdown(self) -> None:
        """Finish every job already queued, then stop."""
        with self._ready:
            self._stopping = True
            self._ready.notify()
        self._thread.join()


class DatabaseLanes:
    """The interactive and bulk lanes of one web process (see the module docstring)."""

    def __init__(
        self,
        *,
        single_writer: bool,
        bulk_max_wait_s: float = BULK_MAX_WAIT_S,
        on_job: JobObserver = _ignore,
    ) -> None:
        """`on_job` hears of every job's wait and run time (`/metrics`: where a start waits)."""
        self.single_writer = single_writer
        self._on_job = on_job
        self._writer = _PriorityThread("lfd-db", bulk_max_wait_s, on_job)
        self._prepare = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="lfd-db-prepare", initializer=_yield_to_the_event_loop
        )
        self._pool: ThreadPoolExecutor | None = None
        if not single_writer:
            self._pool = ThreadPoolExecutor(
                max_workers=POSTGRES_INTERACTIVE_THREADS,
                thread_name_prefix="lfd-db-interactive",
                initializer=_yield_to_the_event_loop,
            )

    @property
    def connections(self) -> int:
        """The most pooled connections the lanes hold at once (one per thread that queries)."""
        return 1 + (POSTGRES_INTERACTIVE_THREADS if self._pool is not None else 0)

    async def interactive(self, fn: Callable[..., T], *args: Any) -> T:
        """Run a short unit of work someone is waiting on, ahead of queued bulk work."""
        call = functools.partial(fn, *args)
        if self._pool is not None:
            return await asyncio.wrap_future(self._pool.submit(self._timed, call, time.monotonic()))
        return await asyncio.wrap_future(self._writer.submit(_INTERACTIVE, call))

    def _timed(self, call: Callable[[], T], queued: float) -> T:
        began = time.monotonic()
        try:
            return call()
        finally:
            _report(self._on_job, _INTERACTIVE, queued, began)

    async def bulk(self, fn: Callable[..., T], *args: Any) -> T:
        """Run a batch job (a group commit); interactive work goes first."""
        return await asyncio.wrap_future(self._writer.submit(_BULK, functools.partial(fn, *args)))

    async def prepare(self, fn: Callable[..., T], *args: Any) -> T:
        """Run a bulk job's CPU-only part (no database) off the writer thread."""
        return await asyncio.wrap_future(self._prepare.submit(functools.partial(fn, *args)))

    def shutdown(self) -> None:
        self._prepare.shutdown(wait=True)
        if self._pool is not None:
            self._pool.shutdown(wait=True)
        self._writer.shutdown()
