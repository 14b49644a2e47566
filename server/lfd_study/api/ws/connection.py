"""The authoritative teleoperation loop behind one WebSocket.

The server owns the simulation: the browser sends the command it holds for step `t`, the
server steps the world once (never faster than the protocol's control rate), answers with
the binary frame for `t + 1`, and hands its pending steps from a separate task to the
store, which commits every socket's batch together once per tick (`group_commit`); the
socket acknowledges the highest committed `t` only after that transaction is durable.
Nothing waits for the disk on the per-step path.

One socket drives a participant at any instant, and the hand-over is atomic:

- A new socket of the same participant in this process first *retires* the old one: a
  flag set without an intervening `await`, so the old connection executes no command from
  then on (every step checks it after its last `await`), then the old one's last batch
  is flushed and its socket closed with `superseded`. Only then does the new connection
  take the participant's session row over in the database (`study.sessions`).
- Every write a connection makes (steps, episode start and end) is fenced by that row in
  the write's own transaction, so a socket superseded from another server process can
  store nothing after the take-over; the hub's `LiveWatch` poll closes it within a second.

Resuming: the new connection continues from the last stored step. The live world of an
unfinished trajectory stays in the hub while its socket is gone and is reused when its
executed controls are exactly the stored ones; otherwise the world is rebuilt by replaying
the stored controls from the initial state, which reproduces it bit for bit. Commands sent
while offline are never replayed: the client learns the step from `episode`.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np

from lfd_study.api.scene import binary_frame, scene_spec
from lfd_study.api.ws.hub import Hub, LiveEpisode, superseded
from lfd_study.api.ws.intervention import DriverGate
from lfd_study.api.ws.protocol import (
    AckMessage,
    CloseCode,
    CommandMessage,
    EndMessage,
    EpisodeMessage,
    HandbackMessage,
    PingMessage,
    PongMessage,
    ProtocolError,
    ServerMessage,
    StartMessage,
    StatusMessage,
    TakeoverMessage,
    encode_frame,
    encode_server_message,
    parse_client_message,
)
from lfd_study.api.ws.records import (
    EpisodeStart,
    InputInfo,
    Socket,
    StepRecord,
    TeleopStore,
    command_step,
)
from lfd_study.sim.success import is_singulated
from lfd_study.study.errors import AppError, SessionEnded

log = logging.getLogger(__name__)

PAUSED_MESSAGE = "The experimenter has paused the study. Please wait; it will go on from here."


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
        self.session_id: int | None = None
        self._pending: list[StepRecord] = []
        self._flush_lock = asyncio.Lock()
        self._wake = asyncio.Event()
        self._committer: asyncio.Task[None] | None = None
        self._closing: asyncio.Task[None] | None = None
        #: Set (without an await) when another connection takes over: nothing runs after.
        self.retired = False
        self.paused = False
        self._last_step_at = 0.0
        self._input: InputInfo | None = None
        #: A resumed episode's stand-still, stored when its first command arrives.
        self._resume_from: dt.datetime | None = None
        #: When the session row became this connection's (a watch reading older is stale).
        self._claimed_at = float("inf")
        self.acked_t = -1
        #: Intervention rollouts: who drives (None for teleoperation).
        self.gate: DriverGate | None = None
        self._rate_hz = 10.0

    # -- lifecycle ----------------------------------------------------------------------

    async def open(self) -> None:
        """Take the participant over (see the module docstring); raises ProtocolError."""
        await self.hub.claim(self.participant_id, self)
        self._committer = asyncio.create_task(self._commit_loop())

    async def claim_session(self) -> None:
        try:
            self.session_id = await self._run_sync(self.store.claim, self.participant_id)
            self._claimed_at = time.monotonic()
        except AppError as exc:
            self.hub.release(self.participant_id, self)
            raise ProtocolError(CloseCode.ENDED, exc.code, exc.message) from None

    async def handle_text(self, text: str) -> None:
        """Process one client message; raises ProtocolError for the caller to close with."""
        msg = parse_client_message(text)
        if self.retired:
            return  # superseded: this socket is closing and executes nothing more
        if isinstance(msg, CommandMessage):
            await self._command(msg, time.perf_counter())
        elif isinstance(msg, StartMessage):
            await self._start(msg)
        elif isinstance(msg, PingMessage):
            await self._send(PongMessage(id=msg.id))
        elif isinstance(msg, TakeoverMessage | HandbackMessage):
            await self._drive(msg)

    async def retire(self, error: ProtocolError) -> None:
        """Another connection takes over: execute nothing more, flush, close with `error`."""
        self.retired = True
        await self.shutdown(error)

    async def shutdown(self, error: ProtocolError | None, close_code: int | None = None) -> None:
        """Flush recorded steps, tell the client why (if an error), close.

        Every caller (the socket's own end, a take-over, a restart) awaits the same closing,
        so nobody proceeds while this connection's last batch is still on its way."""
        if self._closing is None:
            self._closing = asyncio.ensure_future(self._close(error, close_code))
        await asyncio.shield(self._closing)

    async def _close(self, error: ProtocolError | None, close_code: int | None) -> None:
        committer = self._committer
        if committer is not None and committer is not asyncio.current_task():
            committer.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await committer
        try:
            await self.flush()
        except (AppError, Exception) as exc:
            log.warning("could not flush steps on close: %s", exc)
            self._drop_pending()
        self.hub.release(self.participant_id, self)
        with contextlib.suppress(Exception):
            if error is not None:
                await self.socket.send_text(encode_server_message(error.to_message()))
                await self.socket.close(int(error.code), error.error)
            else:
                await self.socket.close(close_code or 1000)

    # -- what the watch reports -----------------------------------------------------------

    async def on_live_state(
        self, status: str, active_session_id: int | None, read_at: float
    ) -> None:
        """The participant's state as the hub's watch read it at `read_at` (monotonic); any
        server may have changed it. A reading begun before this connection's claim is stale."""
        if self.retired or self._closing is not None or read_at < self._claimed_at:
            return
        if active_session_id != self.session_id:
            if status == "withdrawn":
                await self.retire(_withdrawn())
            else:
                await self.retire(superseded())
        elif status == "paused" and not self.paused:
            await self._pause()
        elif status == "active" and self.paused:
            self.paused = False
            with contextlib.suppress(Exception):
                await self._send(StatusMessage(status="active", message="The study goes on."))
        elif status not in ("paused", "active"):
            await self.retire(_withdrawn())

    async def _pause(self) -> None:
        """Nothing is executed from now on; what was executed before is stored (the page
        resumes from there, held, once the experimenter resumes)."""
        self.paused = True
        with contextlib.suppress(AppError, Exception):
            await self.flush()
        self._drop_pending()  # only what the store refused (a take-over meanwhile)
        self.live = None
        with contextlib.suppress(Exception):
            await self._send(StatusMessage(status="paused", message=PAUSED_MESSAGE))

    def _drop_pending(self) -> None:
        if self._pending and self.live is not None:
            self.hub.forget(self.live.trajectory_id)
        self._pending = []

    # -- messages -----------------------------------------------------------------------

    async def _send(self, message: ServerMessage) -> None:
        await self.socket.send_text(encode_server_message(message))

    async def _start(self, msg: StartMessage) -> None:
        began = time.perf_counter()
        if self.paused:
            await self._send(StatusMessage(status="paused", message=PAUSED_MESSAGE))
            return
        # Flush this socket's own unfinished steps first so the store's view is complete.
        await self.flush()
        self._input = InputInfo(
            device=msg.input.device, id=msg.input.id, mapping=msg.input.mapping.model_dump()
        )
        assert self.session_id is not None
        try:
            start = await self._run_sync(
                self.store.begin, self.participant_id, self.session_id, self._input
            )
        except AppError as exc:
            raise self._study_error(exc, CloseCode.NO_TELEOP_TASK) from None
        if self.retired:
            return
        self.live = self._resume(start)
        self.gate = DriverGate(start.robot) if start.robot is not None else None
        self._rate_hz = start.rate_hz or start.config.control_hz
        self.episode_serial += 1
        self._pending = []
        self.acked_t = len(start.controls) - 1
        self._resume_from = start.last_step_at if start.controls else None
        live = self.live
        state = live.world.state()
        await self._send(
            EpisodeMessage(
                episode=self.episode_serial,
                trajectory_id=live.trajectory_id,
                t=live.t,
                attempt=start.attempt,
                task=start.task_kind,
                rate_hz=self._rate_hz,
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
        if self.gate is not None:
            await self._send(self.gate.announce(live.t))
        self.hub.observer.observe_start(time.perf_counter() - began)
        if live.done:
            await self._end()

    def _resume(self, start: EpisodeStart) -> LiveEpisode:
        cached = self.hub.episodes.get(start.trajectory_id)
        if cached is not None and tuple(cached.controls) == start.controls:
            return cached
        live = self.hub.episodes[start.trajectory_id] = LiveEpisode.replayed(start)
        return live

    async def _drive(self, msg: TakeoverMessage | HandbackMessage) -> None:
        """A take-over or hand-back request of the current intervention episode."""
        live = self.live
        if self.paused:
            return
        if live is None or msg.episode != self.episode_serial:
            raise ProtocolError(
                CloseCode.WRONG_EPISODE, "wrong_episode", "no such episode on this connection"
            )
        if self.gate is None:
            raise ProtocolError(
                CloseCode.OUT_OF_ORDER, "not_intervention", "only the robot's rollouts hand over"
            )
        await self._send(self.gate.request(msg, live.t))

    async def _command(self, msg: CommandMessage, received: float) -> None:
        arrived = received
        received_at = dt.datetime.now(dt.UTC)
        live = self.live
        if self.paused:
            return  # sent before the page heard of the pause: not executed, not stored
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
        if self._resume_from is not None:
            await self._store_pause(live, self._resume_from)
        # Authoritative rate: a command early by more than a quarter period waits its turn.
        period = 1.0 / self._rate_hz
        wait = self._last_step_at + 0.75 * period - received
        if wait > 0:
            await asyncio.sleep(wait)
            received = time.perf_counter()
        # The hand-over point: after the last await, before the world moves.
        if self.retired or self.paused or self.live is not live:
            return
        # The state the last step led to is the state before this one: snapshot once.
        before = live.state if live.state is not None else live.world.state()
        control = (float(msg.u[0]), float(msg.u[1]))
        human = True
        if self.gate is not None:
            control, human = self.gate.control(before, control)
        live.world.step(np.array(control))
        after = live.world.state()
        live.state = after
        live.controls.append(control)
        live.success = is_singulated(after, live.world.config)  # from the poses just read
        live.done = live.success or live.t >= live.config.horizon
        assert self._input is not None
        frame = binary_frame(
            after,
            episode=self.episode_serial,
            t=live.t,
            done=live.done,
            success=live.success,
            server_us=int((time.perf_counter() - received) * 1e6),
            u=control,
            human=human and self.gate is not None,
        )
        sent_at = dt.datetime.now(dt.UTC)
        self._pending.append(
            command_step(
                msg,
                state=before,
                control=control,
                human=human,
                device=self._input,
                received_at=received_at,
                sent_at=sent_at,
            )
        )
        self._last_step_at = received
        await self.socket.send_bytes(encode_frame(frame))
        self.hub.observer.observe_step(
            frame.server_us / 1e6, time.perf_counter() - arrived - max(wait, 0.0)
        )
        if live.done:
            await self._end()
        else:
            self._wake.set()

    async def _store_pause(self, live: LiveEpisode, paused_at: dt.datetime) -> None:
        """The first command after a resume: the stand-still since the last stored step."""
        self._resume_from = None
        assert self.session_id is not None
        try:
            await self._run_sync(
                self.store.record_pause,
                self.participant_id,
                self.session_id,
                live.trajectory_id,
                live.t,
                paused_at,
                dt.datetime.now(dt.UTC),
            )
        except AppError as exc:
            raise self._study_error(exc, CloseCode.STUDY_ERROR) from None

    async def _end(self) -> None:
        began = time.perf_counter()
        live = self.live
        assert live is not None
        assert self.session_id is not None
        await self.flush()
        try:
            end = await self._run_sync(
                self.store.finish,
                self.participant_id,
                self.session_id,
                live.trajectory_id,
                live.success,
            )
        except AppError as exc:
            raise self._study_error(exc, CloseCode.STUDY_ERROR) from None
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

    def _study_error(self, exc: AppError, code: CloseCode) -> ProtocolError:
        if isinstance(exc, SessionEnded):
            self.retired = True
            return superseded()
        return ProtocolError(code, exc.code, exc.message)

    # -- durability ---------------------------------------------------------------------

    async def flush(self, *, urgent: bool = True) -> None:
        """Commit pending steps (in order) and acknowledge the highest committed t.

        Urgent unless it is the background tick: someone (an episode's end, a close, a new
        start) waits on it. A batch refused because the session was taken over is dropped
        (it was never acknowledged) and the live world forgotten, so that whoever resumes
        rebuilds it from what is stored."""
        if urgent:
            self.store.expedite()  # our batch already waiting for the tick goes now
        async with self._flush_lock:
            if not self._pending or self.live is None or self.session_id is None:
                return
            batch, self._pending = self._pending, []
            trajectory_id = self.live.trajectory_id
            try:
                high = await self.store.record(
                    self.participant_id, self.session_id, trajectory_id, batch, urgent=urgent
                )
            except SessionEnded:
                self.hub.forget(trajectory_id)
                self._pending = []
                raise
            except BaseException:
                # Not durable: keep the steps for the next try, ahead of newer ones.
                self._pending = batch + self._pending
                raise
            self.acked_t = high
            if self._closing is None:
                with contextlib.suppress(Exception):
                    await self._send(AckMessage(trajectory_id=trajectory_id, t=high))

    async def _commit_loop(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            try:
                # The store's tick sets the pace. Shielded: a take-over cancelling this loop
                # waits for the batch in flight (its own flush takes the same lock) rather
                # than sending it twice.
                await asyncio.shield(self.flush(urgent=False))
            except SessionEnded:
                await self.retire(superseded())
                return
            except AppError as exc:
                await self.shutdown(ProtocolError(CloseCode.STUDY_ERROR, exc.code, exc.message))
                return
            except asyncio.CancelledError:
                raise
            except Exception:
                # A transient database error (a lock held too long, a dropped connection):
                # the steps stay pending, unacknowledged, and are retried on the next tick.
                log.warning("step commit failed; retrying", exc_info=True)
                self._wake.set()


def _withdrawn() -> ProtocolError:
    return ProtocolError(CloseCode.ENDED, "withdrawn", "Your participation has ended. Thank you.")
