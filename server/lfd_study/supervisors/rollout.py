"""Rolling a supervisor out in the world, for demonstrations, benchmarks and the CLI."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import SceneState
from lfd_study.sim.success import is_singulated
from lfd_study.sim.world import SingulationWorld

Policy = Callable[[SceneState], npt.NDArray[np.float64]]


@dataclass(frozen=True)
class Rollout:
    """The states visited and the controls given in them; `states` has one more entry."""

    states: list[SceneState]
    controls: list[npt.NDArray[np.float64]]
    success: bool

    @property
    def steps(self) -> int:
        """Control steps taken."""
        return len(self.controls)

    def pairs(self) -> list[tuple[SceneState, npt.NDArray[np.float64]]]:
        """(state, control) pairs, the shape a demonstration dataset wants."""
        return list(zip(self.states[:-1], self.controls, strict=True))


def rollout(
    config: WorldConfig,
    initial_state: SceneState,
    policy: Policy,
    horizon: int | None = None,
    stop_on_success: bool = True,
) -> Rollout:
    """Run `policy` from `initial_state` for up to `horizon` steps (default the config's)."""
    limit = config.horizon if horizon is None else horizon
    world = SingulationWorld(config)
    world.reset_to(initial_state)
    states, controls = [initial_state], []
    success = is_singulated(initial_state, config)
    for _ in range(limit):
        if success and stop_on_success:
            break
        control = np.asarray(policy(states[-1]), dtype=np.float64)
        world.step(control)
        controls.append(control)
        states.append(world.state())
        success = world.is_success()
    return Rollout(states, controls, success)


class SupportsAct(Protocol):
    """Anything that labels a state with a normalised control."""

    def act(self, state: SceneState) -> npt.NDArray[np.float64]: ...


def rollout_supervisor(
    config: WorldConfig,
    initial_state: SceneState,
    supervisor: SupportsAct,
    horizon: int | None = None,
) -> list[tuple[SceneState, npt.NDArray[np.float64]]]:
    """A supervisor's demonstration from `initial_state`: (state, control) pairs."""
    return rollout(config, initial_state, supervisor.act, horizon).pairs()
