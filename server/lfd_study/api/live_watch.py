"""What every open participant page of this server must hear at once, read in one query.

An experimenter's pause, resume or withdrawal, and a take-over of a participant's teleop
socket by another server process, are all rows in the database: whichever process wrote
them, this one learns of them by reading the participants it serves (`study.sessions.
live_states`) every `interval_s` — one query per tick for all of its pages, not one per
page. The teleop sockets get the reading directly (`TeleopConnection.on_live_state`), the
pages without a socket through their server-sent event streams (`subscribe`). A write made
in this process calls `poke` so its own pages hear it without waiting for the tick.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field

from lfd_study.api.ws.hub import Hub
from lfd_study.study.sessions import LiveState

log = logging.getLogger(__name__)

ReadStates = Callable[[Sequence[int]], Awaitable[dict[int, LiveState]]]


@dataclass
class LiveWatch:
    hub: Hub
    read: ReadStates
    interval_s: float = 0.25
    _subscribers: dict[int, set[asyncio.Queue[LiveState | None]]] = field(default_factory=dict)
    _poke: asyncio.Event = field(default_factory=asyncio.Event)
    _task: asyncio.Task[None] | None = None
    _ending: bool = False

    def start(self) -> None:
        self._task = asyncio.create_task(self._run())

    def end_streams(self) -> None:
        """End every event stream now (a shutdown begins; their pages reopen them)."""
        self._ending = True
        for queues in self._subscribers.values():
            for q in queues:
                with contextlib.suppress(asyncio.QueueFull):
                    q.put_nowait(None)

    async def stop(self) -> None:
        """End every event stream and the poll."""
        self.end_streams()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    def poke(self) -> None:
        self._poke.set()

    def subscribe(self, participant_id: int) -> asyncio.Queue[LiveState | None]:
        """A queue of the participant's readings (each tick's; None: the stream must end)."""
        q: asyncio.Queue[LiveState | None] = asyncio.Queue(maxsize=64)
        if self._ending:
            q.put_nowait(None)
        self._subscribers.setdefault(participant_id, set()).add(q)
        self.poke()
        return q

    def unsubscribe(self, participant_id: int, q: asyncio.Queue[LiveState | None]) -> None:
        queues = self._subscribers.get(participant_id)
        if queues is not None:
            queues.discard(q)
            if not queues:
                del self._subscribers[participant_id]

    async def _run(self) -> None:
        while True:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._poke.wait(), self.interval_s)
            self._poke.clear()
            participants = sorted(set(self.hub.connections) | set(self._subscribers))
            if not participants:
                continue
            read_at = time.monotonic()
            try:
                states = await self.read(participants)
            except Exception:
                log.warning("could not read the participants' live state", exc_info=True)
                continue
            await self._deliver(states, read_at)

    async def _deliver(self, states: dict[int, LiveState], read_at: float) -> None:
        changes = []
        for pid, conn in list(self.hub.connections.items()):
            state = states.get(pid)
            if state is not None:
                changes.append(conn.on_live_state(state.status, state.active_session_id, read_at))
        for pid, queues in list(self._subscribers.items()):
            state = states.get(pid)
            if state is None:
                continue
            for q in list(queues):
                with contextlib.suppress(asyncio.QueueFull):
                    q.put_nowait(state)
        # A take-over's retire flushes and closes: run them side by side, not one by one.
        results = await asyncio.gather(*changes, return_exceptions=True)
        for r in results:
            if isinstance(r, BaseException):
                log.warning("a live-state change failed: %s", r)
