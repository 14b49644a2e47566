"""What the teleoperation socket exchanges across its seams, and nothing else.

What it asks of the study (`TeleopStore`, implemented by `step_store`), the records it
hands over and gets back (`InputInfo`, `EpisodeStart`, `StepRecord`, `EpisodeEnd`), what it
reports (`TeleopObserver`, implemented by `api.metrics`) and what it writes to (`Socket`).
Kept apart from the loop (`connection`) so that the store, the group commit and the tests
depend on these few types rather than on the loop.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from lfd_study.api.ws.protocol import CommandMessage
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.rollout import Policy
from lfd_study.sim.state import SceneState
from lfd_study.study.kernel.steps import StepTiming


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
    #: Every stored step's control, in order (the next command is for t = len(controls)).
    controls: tuple[tuple[float, float], ...]
    #: When the last stored step was executed (None before the first).
    last_step_at: dt.datetime | None = None
    #: Intervention rollouts: the robot's policy θ_k (None: the participant drives).
    robot: Policy | None = None
    #: Steps per second the episode runs at (the protocol's rate × an HG phase's speed).
    rate_hz: float | None = None


@dataclass(frozen=True)
class StepRecord:
    """One executed step; the state is serialised by the store, off the event loop."""

    t: int
    state: SceneState
    control: tuple[float, float]
    #: None for a robot-driven step (intervention rollouts).
    raw_input: dict[str, Any] | None
    server_time: dt.datetime
    driver: str = "human"
    timing: StepTiming | None = None
    #: The browser's clock when it sent the command (ms, performance.now).
    client_time: float | None = None


def command_step(
    msg: CommandMessage,
    *,
    state: SceneState,
    control: tuple[float, float],
    human: bool,
    device: InputInfo,
    received_at: dt.datetime,
    sent_at: dt.datetime,
) -> StepRecord:
    """The record of the step a command led to: `state` before it, the executed `control`,
    the participant's raw input when they drove it, and the browser's and server's times."""
    raw = {"device": device.device, "id": device.id, "mapping": device.mapping}
    return StepRecord(
        t=msg.t,
        state=state,
        control=control,
        raw_input={**raw, "values": list(msg.raw)} if human else None,
        server_time=sent_at,
        driver="human" if human else "robot",
        timing=StepTiming(
            client_frame_t=msg.frame_t,
            server_received_at=received_at,
            server_step_ms=(sent_at - received_at).total_seconds() * 1e3,
            server_sent_at=sent_at,
            round_trip_ms=msg.rtt_ms,
            frame_displayed_ms=msg.shown_ms,
        ),
        client_time=msg.client_ms,
    )


@dataclass(frozen=True)
class EpisodeEnd:
    success: bool
    can_redo: bool


class TeleopStore(Protocol):
    """The study engine as the socket needs it; every call is a committed unit of work.

    ``session_id`` is the connection's session row: every call but `claim` is refused
    (`SessionEnded`) once another connection has taken the participant over.
    """

    def claim(self, participant_id: int) -> int:
        """Take the participant's one live session over; returns its id."""
        ...

    def begin(
        self, participant_id: int, session_id: int, input_info: InputInfo
    ) -> EpisodeStart: ...

    async def record(
        self,
        participant_id: int,
        session_id: int,
        trajectory_id: int,
        steps: Sequence[StepRecord],
        *,
        urgent: bool,
    ) -> int:
        """Commit `steps` (with the next tick's group, or at once if `urgent`); return the
        highest committed t of the trajectory."""
        ...

    def expedite(self) -> None:
        """Commit the batches waiting for the next tick now (someone waits behind one)."""
        ...

    def finish(
        self, participant_id: int, session_id: int, trajectory_id: int, success: bool
    ) -> EpisodeEnd: ...

    def record_pause(
        self,
        participant_id: int,
        session_id: int,
        trajectory_id: int,
        t: int,
        paused_at: dt.datetime,
        resumed_at: dt.datetime,
    ) -> None:
        """Store that the demonstration stood still before step `t` (a reload, a pause)."""
        ...


class TeleopObserver(Protocol):
    """What the socket reports about its latency (`api.metrics.Metrics`); seconds."""

    def observe_step(self, step_s: float, turnaround_s: float) -> None: ...
    def observe_start(self, seconds: float) -> None: ...
    def observe_end(self, seconds: float) -> None: ...


class Unobserved:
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
