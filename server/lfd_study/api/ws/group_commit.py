"""Group commit: one transaction per tick for every live session's pending steps.

Each socket used to commit its own batch every 0.2 s, and at SQLite's ``synchronous=FULL``
every commit costs an fsync: forty sessions meant 200 transactions a second, which filled
the database thread by ~25 sessions (issue 14). Here the sockets hand their batches to one
:class:`GroupCommitter`, which stores all of them in one transaction per tick, checking
every batch against the group's rows read once, so that one session's refused batch (a
conflict, a withdrawn participant) fails alone and the others still commit
(:func:`store_group`).

The durability promise is unchanged: a socket's :meth:`GroupCommitter.record` returns
(and the socket acknowledges) only after the transaction holding its steps has committed.
A batch marked ``urgent`` (an episode's last steps, a closing socket) is committed at once,
alone, on the database's interactive lane (ahead of queued group work), and
:meth:`GroupCommitter.expedite` sends the group waiting for its tick now: a socket's
earlier batch may be in it, and its urgent one waits behind that. So an episode's `end` is
not a tick late.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from lfd_study.api.ws.records import StepRecord
from lfd_study.db.engine import unit_of_work
from lfd_study.study.errors import AppError
from lfd_study.study.kernel.steps import (
    CleanStep,
    StepBatch,
    clean_steps,
    store_step_batches,
)
from lfd_study.study.sessions import lock_live_sessions

log = logging.getLogger(__name__)

RunBulk = Callable[..., Awaitable[Any]]
#: Called after every group commit with (seconds the transaction took, steps stored, batches).
CommitObserver = Callable[[float, int, int], None]


@dataclass
class _Batch:
    participant_id: int
    session_id: int
    trajectory_id: int
    steps: Sequence[StepRecord]
    future: asyncio.Future[int]


#: (participant, the socket's session row, trajectory, steps)
Batch = tuple[int, int, int, Sequence[StepRecord]]
Prepared = tuple[int, int, int, list[CleanStep] | AppError]


def prepare_group(batches: Sequence[Batch]) -> list[Prepared]:
    """Check and serialise every batch (no database: runs beside the writer thread, so that
    episodes' starts and finishes do not wait for the states' JSON)."""
    out: list[Prepared] = []
    for participant_id, session_id, trajectory_id, steps in batches:
        try:
            cleaned: list[CleanStep] | AppError = clean_steps(steps)  # records are StepLike
        except AppError as exc:
            cleaned = exc
        out.append((participant_id, session_id, trajectory_id, cleaned))
    return out


def store_group(
    factory: sessionmaker[Session], prepared: Sequence[Prepared]
) -> tuple[list[int | AppError], int]:
    """Store every prepared batch in one transaction; per batch its highest stored t or its
    error, and the number of steps stored.

    The group's work is done once, not per batch: one query locks every socket's session
    row (`lock_live_sessions`, the take-over fence), `store_step_batches` reads the group's
    trajectories and their highest t together, checks each batch against them in Python and
    inserts all accepted steps in one executemany. A batch the study refuses — one from a
    socket whose session was taken over among them — gets its own error and writes nothing;
    any other error aborts the whole transaction (nothing of it is acknowledged, and the
    sockets retry).
    """
    outcomes: list[int | AppError] = []
    stored = 0
    with unit_of_work(factory) as s:
        fences = lock_live_sessions(
            s, [sid for _, sid, _, cleaned in prepared if not isinstance(cleaned, AppError)]
        )
        batches: list[StepBatch] = []
        at: list[int] = []
        for participant_id, session_id, trajectory_id, cleaned in prepared:
            if isinstance(cleaned, AppError):
                outcomes.append(cleaned)
                continue
            refusal = fences[session_id]
            if refusal is not None:
                outcomes.append(refusal)
                continue
            at.append(len(outcomes))
            outcomes.append(-1)  # replaced below
            batches.append(StepBatch(trajectory_id, cleaned, owner_id=participant_id))
        for i, ack in zip(at, store_step_batches(s, batches), strict=True):
            if isinstance(ack, AppError):
                outcomes[i] = ack
            else:
                outcomes[i] = ack.highest_t
                stored += ack.inserted
    return outcomes, stored


def commit_group(
    factory: sessionmaker[Session], batches: Sequence[Batch]
) -> tuple[list[int | AppError], int]:
    """:func:`prepare_group` then :func:`store_group`, on the caller's thread."""
    return store_group(factory, prepare_group(batches))


class GroupCommitter:
    """Collects the sockets' batches and commits them together, one tick apart."""

    def __init__(
        self,
        factory: sessionmaker[Session],
        run_bulk: RunBulk,
        run_prepare: RunBulk,
        run_interactive: RunBulk,
        interval_s: float,
        observe: CommitObserver | None = None,
    ) -> None:
        self._factory = factory
        self._run_bulk = run_bulk
        self._run_prepare = run_prepare
        self._run_interactive = run_interactive
        self.interval_s = interval_s
        self._observe = observe
        self._pending: list[_Batch] = []
        self._wake = asyncio.Event()
        self._urgent = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._last_commit = 0.0
        self._stopping = False

    async def record(
        self,
        participant_id: int,
        session_id: int,
        trajectory_id: int,
        steps: Sequence[StepRecord],
        *,
        urgent: bool = False,
    ) -> int:
        """Commit `steps` with the next group (alone and at once if `urgent`); the
        trajectory's highest committed t."""
        if urgent:
            return await self._commit_alone(participant_id, session_id, trajectory_id, steps)
        future: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        self._pending.append(_Batch(participant_id, session_id, trajectory_id, steps, future))
        self._wake.set()
        return await future

    def expedite(self) -> None:
        if self._pending:
            self._urgent.set()
            self._wake.set()

    async def _commit_alone(
        self, participant_id: int, session_id: int, trajectory_id: int, steps: Sequence[StepRecord]
    ) -> int:
        started = time.perf_counter()
        outcomes, stored = await self._run_interactive(
            commit_group, self._factory, [(participant_id, session_id, trajectory_id, steps)]
        )
        if self._observe is not None:
            self._observe(time.perf_counter() - started, stored, 1)
        outcome = outcomes[0]
        if isinstance(outcome, AppError):
            raise outcome
        assert isinstance(outcome, int)
        return outcome

    def start(self) -> None:
        """Run the ticks; the first commit is one tick from now (batches group from the start)."""
        self._last_commit = asyncio.get_running_loop().time()
        self._task = asyncio.create_task(self._run(), name="lfd-group-commit")

    async def stop(self) -> None:
        """Commit what is pending, then stop (called after the sockets flushed on close)."""
        if self._task is None:
            return
        self._stopping = True
        self._wake.set()
        self._urgent.set()
        await self._task
        self._task = None

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await self._wake.wait()
            self._wake.clear()
            delay = self._last_commit + self.interval_s - loop.time()
            if delay > 0 and not self._urgent.is_set():
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._urgent.wait(), delay)
            self._last_commit = loop.time()
            await self._commit_pending()
            if self._stopping and not self._pending:
                return

    async def _commit_pending(self) -> None:
        self._urgent.clear()
        batches, self._pending = self._pending, []
        batches = [b for b in batches if not b.future.done()]
        if not batches:
            return
        started = time.perf_counter()
        try:
            prepared = await self._run_prepare(
                prepare_group,
                [(b.participant_id, b.session_id, b.trajectory_id, b.steps) for b in batches],
            )
            outcomes, stored = await self._run_bulk(store_group, self._factory, prepared)
        except Exception as exc:
            # Nothing of the group is durable: every socket keeps its steps and retries.
            log.warning("group commit of %d batches failed: %s", len(batches), exc)
            for b in batches:
                if not b.future.done():
                    b.future.set_exception(exc)
            return
        if self._observe is not None:
            self._observe(time.perf_counter() - started, stored, len(batches))
        for b, outcome in zip(batches, outcomes, strict=True):
            if b.future.done():  # the socket gave up waiting; its steps are stored anyway
                continue
            if isinstance(outcome, AppError):
                b.future.set_exception(outcome)
            else:
                b.future.set_result(outcome)
