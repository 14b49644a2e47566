"""This process's live teleop sockets and worlds: one socket per participant at a time.

`Hub.claim` is the in-process half of the atomic take-over (the database's session row is
the other, `study.sessions`): the participant's old connection is retired — it executes
nothing more, its last batch is flushed, it is closed with `superseded` — before the new
one takes the row over. The live worlds of unfinished episodes stay here while their
socket is gone, so that a reconnect resumes exactly (`LiveEpisode.replayed` rebuilds one
that is not here).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from lfd_study.api.ws.protocol import CloseCode, ProtocolError
from lfd_study.api.ws.records import EpisodeStart, TeleopObserver, Unobserved
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import SceneState
from lfd_study.sim.world import SingulationWorld

SUPERSEDED_MESSAGE = "This study is open in another tab — continue there, or take it back here."


@dataclass
class LiveEpisode:
    """A running episode's world; survives its socket so a reconnect resumes exactly."""

    trajectory_id: int
    config: WorldConfig
    world: SingulationWorld
    #: The controls executed so far (the world is at step len(controls)).
    controls: list[tuple[float, float]]
    done: bool = False
    success: bool = False
    #: Snapshot of the world at the current step (None until taken).
    state: SceneState | None = None

    @property
    def t(self) -> int:
        return len(self.controls)

    @classmethod
    def replayed(cls, start: EpisodeStart) -> LiveEpisode:
        """The episode `start` resumes, its world rebuilt by replaying every stored control
        from the initial state: bit for bit (restoring the last stored state would not be:
        the solver's warm start would be lost)."""
        world = SingulationWorld(start.config)
        world.reset_to(start.initial_state)
        for control in start.controls:
            world.step(np.array(control))
        live = cls(start.trajectory_id, start.config, world, list(start.controls))
        live.success = world.is_success()
        live.done = live.success or live.t >= start.config.horizon
        return live


class LiveConnection(Protocol):
    """What the hub and its readers ask of a socket (`connection.LiveConnection`)."""

    live: LiveEpisode | None

    async def claim_session(self) -> None: ...
    async def retire(self, error: ProtocolError) -> None: ...
    async def shutdown(
        self, error: ProtocolError | None, close_code: int | None = None
    ) -> None: ...
    async def on_live_state(
        self, status: str, active_session_id: int | None, read_at: float
    ) -> None: ...


@dataclass
class Hub:
    """All live connections and episodes of this process (one active socket per participant)."""

    connections: dict[int, LiveConnection] = field(default_factory=dict)
    episodes: dict[int, LiveEpisode] = field(default_factory=dict)
    observer: TeleopObserver = field(default_factory=Unobserved)
    _locks: dict[int, asyncio.Lock] = field(default_factory=dict)

    async def claim(self, participant_id: int, conn: LiveConnection) -> None:
        """Make `conn` the participant's socket: the old one is retired (it executes nothing
        more, its last batch is flushed, it is closed), then the session row taken over.
        Claims of one participant run one at a time."""
        lock = self._locks.setdefault(participant_id, asyncio.Lock())
        async with lock:
            old = self.connections.get(participant_id)
            self.connections[participant_id] = conn
            if old is not None and old is not conn:
                await old.retire(superseded())
            await conn.claim_session()

    def release(self, participant_id: int, conn: LiveConnection) -> None:
        if self.connections.get(participant_id) is conn:
            del self.connections[participant_id]

    def forget(self, trajectory_id: int) -> None:
        """The live world ran ahead of the store (steps refused or lost): rebuild it next time."""
        self.episodes.pop(trajectory_id, None)

    async def close_all(self, code: int = 1012) -> None:
        """Graceful restart: flush what is in flight, then close every socket with 1012."""
        for conn in list(self.connections.values()):
            await conn.shutdown(None, close_code=code)


def superseded() -> ProtocolError:
    return ProtocolError(CloseCode.SUPERSEDED, "superseded", SUPERSEDED_MESSAGE)
