"""The authoritative teleoperation loop behind one WebSocket.

The server owns the simulation: the browser sends the command it holds for step `t`, the
server steps the world once (never faster than the protocol's control rate), answers with
the binary frame for `t + 1`, and hands its pending steps from a separate task to the
store, which commits every socket's batch together once per tick (`group_commit`); the
socket acknowledges the highest committed `t` only after that transaction is durable.
Nothing waits for the disk on the per-step path.

Resuming: the live world of an unfinished trajectory stays in the hub while its socket is
gone; a new connection (a reload, a reconnect) first waits until the old one has flushed
its steps, then continues from the last committed step — from the live world when it is
exactly there, otherwise rebuilt from the stored states. Commands sent while offline are
never replayed: the client learns the step from `episode` and starts from there.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from lfd_study.api.scene import binary_frame, scene_spec
from lfd_study.api.ws.protocol import (
    AckMessage,
    CloseCode,
    CommandMessage,
    EndMessage,
    EpisodeMessage,
    PingMessage,
    PongMessage,
    ProtocolError,
    ServerMessage,
    StartMessage,
    encode_frame,
    encode_server_message,
    parse_client_message,
)
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import SceneState
from lfd_study.sim.world import SingulationWorld
from lfd_study.study.errors import AppError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class InputInfo:
    device: str
    id: str
    mapping: dict[str, Any]


@dataclass(frozen=True)
class EpisodeStart:
    """What the store says about the participant's current teleop episode."""

    trajectory_id: int
    attempt: int
    task_kind: str
    config: WorldConfig
    initial_state: SceneState
    #: The last committed step (state before its control, the control), or None.
    last_step: tuple[int, SceneState, tuple[float, float]] | None


@dataclass(frozen=True)
class StepRecord:
    """One executed step; the state is serialised by the store, off the event loop."""

    t: int
    state: SceneState
    control: tuple[float, float]
    raw_input: dict[str, Any]
    server_time: dt.datetime


@dataclass(frozen=True)
class EpisodeEnd:
    success: bool
    can_redo: bool


class TeleopStore(Protocol):
    """The study engine as the socket needs it; every call is a committed unit of work."""

    def begin(self, participant_id: int, input_info: InputInfo) -> EpisodeStart: ...

    async def record(
        self,
        participant_id: int,
        trajectory_id: int,
        steps: Sequence[StepRecord],
        *,
        urgent: bool,
    ) -> int:
        """Commit `steps` (with the next tick's group, or at once if `urgent`); return the
        highest committed t of the trajectory."""
        ...

    def finish(self, participant_id: int, trajectory_id: int, success: bool) -> EpisodeEnd: ...


class TeleopObserver(Protocol):
    """What the socket reports about its latency (`api.metrics.Metrics`); seconds."""

    def observe_step(self, step_s: float, turnaround_s: float) -> None: ...
    def observe_start(self, seconds: float) -> None: ...
    def observe_end(self, seconds: float) -> None: ...


class _Unobserved:
    def observe_step(self, step_s: float, turnaround_s: float) -> None:
        pass

    def observe_start(self, seconds: float) -> None:
        pass

    def observe_end(self, seconds: float) -> None:
        pass


class Socket(Protocol):
    async def send_text(self, data: str) -> None: ...
    async def send_bytes(self, data: bytes) -> None: ...
    async def close(self, code: int = 1000, reason: str | None = None) -> None: ...


@dataclass
class LiveEpisode:
    """A running episode's world; survives its socket so a reconnect resumes exactly."""

    trajectory_id: int
    config: WorldConfig
    world: SingulationWorld
    #: The step index of the state the world is in (= next command's t).
    t: int
    done: bool = False
    success: bool = False
    #: Snapshot of the world at step `t` (None until taken).
    state: SceneState | None = None


@dataclass
class Hub:
    """All live connections and episodes of this process (one active socket per participant)."""

    connections: dict[int, TeleopConnection] = field(default_factory=dict)
    episodes: dict[int, LiveEpisode] = field(default_factory=dict)
    observer: TeleopObserver = field(default_factory=_Unobserved)
    _lock: asyncio.Lock = field(default_factory=asyncio.Lock)

    async def claim(self, participant_id: int, conn: TeleopConnection) -> None:
        """Make `conn` the participant's socket; an older one is closed and flushed first."""
        async with self._lock:
            old = self.connections.get(participant_id)
            self.connections[participant_id] = conn
        if old is not None and old is not conn:
            await old.shutdown(
                ProtocolError(
                    CloseCode.SUPERSEDED, "superseded", "this session continues in another window"
                )
            )

    def release(self, participant_id: int, conn: TeleopConnection) -> None:
        if self.connections.get(participant_id) is conn:
            del self.connections[participant_id]

    async def close_all(self, code: int = 1012) -> None:
        """Graceful restart: flush what is in flight, then close every socket with 1012."""
        for conn in list(self.connections.values()):
            await conn.shutdown(None, close_code=code)


class TeleopConnection:
    """One participant's socket: validates messages, steps the world, streams frames."""

    def __init__(
        self,
        socket: Socket,
        participant_id: int,
        store: TeleopStore,
        hub: Hub,
        *,
        run_sync: Callable[..., Awaitable[Any]] | None = None,
    ) -> None:
        self.socket = socket
        self.participant_id = participant_id
        self.store = store
        self.hub = hub
        self._run_sync = run_sync or asyncio.to_thread
        self.episode_serial = 0
        self.live: LiveEpisode | None = None
        self._pending: list[StepRecord] = []
        self._flush_lock = asyncio.Lock()
        self._wake = asyncio.Event()
        self._committer: asyncio.Task[None] | None = None
        self._closed = False
        self._last_step_at = 0.0
        self._input: InputInfo | None = None
        self.acked_t = -1

    # -- lifecycle ----------------------------------------------------------------------

    async def open(self) -> None:
        await self.hub.claim(self.participant_id, self)
        self._committer = asyncio.create_task(self._commit_loop())

    async def handle_text(self, text: str) -> None:
        """Process one client message; raises ProtocolError for the caller to close with."""
        msg = parse_client_message(text)
        if isinstance(msg, CommandMessage):
            await self._command(msg, time.perf_counter())
        elif isinstance(msg, StartMessage):
            await self._start(msg)
        elif isinstance(msg, PingMessage):
            await self._send(PongMessage(id=msg.id))

    async def shutdown(self, error: ProtocolError | None, close_code: int | None = None) -> None:
        """Flush recorded steps, tell the client why (if an error), close. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._committer is not None and self._committer is not asyncio.current_task():
            self._committer.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._committer
        try:
            await self.flush()
        except AppError as exc:
            log.warning("could not flush steps on close: %s", exc.message)
        self.hub.release(self.participant_id, self)
        with contextlib.suppress(Exception):
            if error is not None:
                await self.socket.send_text(encode_server_message(error.to_message()))
                await self.socket.close(int(error.code), error.error)
            else:
                await self.socket.close(close_code or 1000)

    # -- messages -----------------------------------------------------------------------

    async def _send(self, message: ServerMessage) -> None:
        await self.socket.send_text(encode_server_message(message))

    async def _start(self, msg: StartMessage) -> None:
        began = time.perf_counter()
        # Flush this socket's own unfinished steps first so the store's view is complete.
        await self.flush()
        self._input = InputInfo(
            device=msg.input.device, id=msg.input.id, mapping=msg.input.mapping.model_dump()
        )
        try:
            start = await self._run_sync(self.store.begin, self.participant_id, self._input)
        except AppError as exc:
            raise ProtocolError(CloseCode.NO_TELEOP_TASK, exc.code, exc.message) from None
        self.live = self._resume(start)
        self.episode_serial += 1
        self._pending = []
        self.acked_t = start.last_step[0] if start.last_step else -1
        live = self.live
        state = live.world.state()
        await self._send(
            EpisodeMessage(
                episode=self.episode_serial,
                trajectory_id=live.trajectory_id,
                t=live.t,
                attempt=start.attempt,
                task=start.task_kind,
                rate_hz=live.config.control_hz,
                horizon=live.config.horizon,
                acked_t=self.acked_t,
                scene=scene_spec(live.config, state),
            )
        )
        frame = binary_frame(
            state,
            episode=self.episode_serial,
            t=live.t,
            done=live.done,
            success=live.world.is_success(),
            server_us=0,
            u=(0.0, 0.0),
        )
        await self.socket.send_bytes(encode_frame(frame))
        self.hub.observer.observe_start(time.perf_counter() - began)
        if live.done:
            await self._end()

    def _resume(self, start: EpisodeStart) -> LiveEpisode:
        next_t = start.last_step[0] + 1 if start.last_step else 0
        cached = self.hub.episodes.get(start.trajectory_id)
        if cached is not None and cached.t == next_t:
            return cached
        world = SingulationWorld(start.config)
        if start.last_step is None:
            world.reset_to(start.initial_state)
        else:
            # Steps store the state *before* their control; re-execute the last one.
            _, before, control = start.last_step
            world.reset_to(before)
            world.step(np.array(control))
        live = LiveEpisode(start.trajectory_id, start.config, world, next_t)
        live.success = world.is_success()
        live.done = live.success or next_t >= start.config.horizon
        self.hub.episodes[start.trajectory_id] = live
        return live

    async def _command(self, msg: CommandMessage, received: float) -> None:
        arrived = received
        live = self.live
        if live is None or msg.episode != self.episode_serial:
            raise ProtocolError(
                CloseCode.WRONG_EPISODE, "wrong_episode", "no such episode on this connection"
            )
        if msg.trajectory_id != live.trajectory_id:
            raise ProtocolError(
                CloseCode.WRONG_EPISODE,
                "wrong_trajectory",
                "that trajectory is not this participant's current episode",
            )
        if live.done:
            raise ProtocolError(CloseCode.OUT_OF_ORDER, "episode_over", "the episode has ended")
        if msg.t < live.t:
            raise ProtocolError(
                CloseCode.OUT_OF_ORDER, "replay", f"step {msg.t} was already executed"
            )
        if msg.t > live.t:
            raise ProtocolError(
                CloseCode.OUT_OF_ORDER, "out_of_order", f"expected step {live.t}, got {msg.t}"
            )
        # Authoritative rate: a command early by more than a quarter period waits its turn.
        period = 1.0 / live.config.control_hz
        wait = self._last_step_at + 0.75 * period - received
        if wait > 0:
            await asyncio.sleep(wait)
            received = time.perf_counter()
        # The state the last step led to is the state before this one: snapshot once.
        before = live.state if live.state is not None else live.world.state()
        control = (float(msg.u[0]), float(msg.u[1]))
        live.world.step(np.array(control))
        after = live.world.state()
        live.state = after
        live.t += 1
        live.success = live.world.is_success()
        live.done = live.success or live.t >= live.config.horizon
        assert self._input is not None
        self._pending.append(
            StepRecord(
                t=msg.t,
                state=before,
                control=control,
                raw_input={
                    "device": self._input.device,
                    "id": self._input.id,
                    "mapping": self._input.mapping,
                    "values": list(msg.raw),
                },
                server_time=dt.datetime.now(dt.UTC),
            )
        )
        self._last_step_at = received
        frame = binary_frame(
            after,
            episode=self.episode_serial,
            t=live.t,
            done=live.done,
            success=live.success,
            server_us=int((time.perf_counter() - received) * 1e6),
            u=control,
        )
        await self.socket.send_bytes(encode_frame(frame))
        self.hub.observer.observe_step(
            frame.server_us / 1e6, time.perf_counter() - arrived - max(wait, 0.0)
        )
        if live.done:
            await self._end()
        else:
            self._wake.set()

    async def _end(self) -> None:
        began = time.perf_counter()
        live = self.live
        assert live is not None
        await self.flush()
        try:
            end = await self._run_sync(
                self.store.finish, self.participant_id, live.trajectory_id, live.success
            )
        except AppError as exc:
            raise ProtocolError(CloseCode.STUDY_ERROR, exc.code, exc.message) from None
        self.hub.episodes.pop(live.trajectory_id, None)
        await self._send(
            EndMessage(
                trajectory_id=live.trajectory_id,
                t=live.t,
                success=end.success,
                can_redo=end.can_redo,
            )
        )
        self.hub.observer.observe_end(time.perf_counter() - began)

    # -- durability ---------------------------------------------------------------------

    async def flush(self, *, urgent: bool = True) -> None:
        """Commit pending steps (in order) and acknowledge the highest committed t.

        Urgent unless it is the background tick: someone (an episode's end, a close, a new
        start) waits on it."""
        async with self._flush_lock:
            if not self._pending or self.live is None:
                return
            batch, self._pending = self._pending, []
            trajectory_id = self.live.trajectory_id
            try:
                high = await self.store.record(
                    self.participant_id, trajectory_id, batch, urgent=urgent
                )
            except BaseException:
                # Not durable: keep the steps for the next try, ahead of newer ones.
                self._pending = batch + self._pending
                raise
            self.acked_t = high
            if not self._closed:
                with contextlib.suppress(Exception):
                    await self._send(AckMessage(trajectory_id=trajectory_id, t=high))

    async def _commit_loop(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            try:
                await self.flush(urgent=False)  # the store's tick sets the pace
            except AppError as exc:
                await self.shutdown(ProtocolError(CloseCode.STUDY_ERROR, exc.code, exc.message))
                return
            except Exception:
                # A transient database error (a lock held too long, a dropped connection):
                # the steps stay pending, unacknowledged, and are retried on the next tick.
                log.warning("step commit failed; retrying", exc_info=True)
                self._wake.set()
