"""The engine's view of the simulator: configs from protocol settings, initial states,
server-side rollouts. Kept in one small module so the engine itself stays sim-agnostic."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lfd_study.sim.config import ControlBounds, WorldConfig
from lfd_study.sim.initial_states import STATE_SET_VERSION, held_out_states, training_state
from lfd_study.sim.state import SceneState
from lfd_study.sim.world import SingulationWorld
from lfd_study.study.errors import Conflict
from lfd_study.study.protocol import Settings

Control = tuple[float, float]
Actor = Callable[[SceneState], Control]

SUBSTEPS = 20


def world_config(settings: Settings) -> WorldConfig:
    """The simulator config a protocol's settings describe (rate, horizon, bounds)."""
    return WorldConfig(
        horizon=settings.horizon,
        control_hz=settings.control_hz,
        substeps=SUBSTEPS,
        physics_dt=1.0 / (settings.control_hz * SUBSTEPS),
        bounds=ControlBounds(
            rotation_deg=settings.control_bounds.rotation_deg,
            extension_cm=settings.control_bounds.extension_cm,
        ),
    )


def sampled_state_set() -> str:
    """The version of the initial-state sampler this build runs."""
    return STATE_SET_VERSION


def require_state_set(study_id: int, version: str) -> None:
    """Refuse to draw states for a study begun on another initial-state set.

    A study's HC and RC data, and its held-out evaluations, must all come from one
    distribution: a study started by a build with another sampler is finished by that
    build (its stored data stays readable, analysable and exportable by any).
    """
    if version != STATE_SET_VERSION:
        raise Conflict(
            f"study {study_id} draws its initial states from {version}, but this build "
            f"samples {STATE_SET_VERSION}; continue it with the build that started it, or "
            "start a new study"
        )


def initial_state_json(config: WorldConfig, stream: int, index: int) -> str:
    """Member `index` of a participant's training stream, as JSON."""
    return training_state(config, stream, index).to_json()


def held_out_state_jsons(config: WorldConfig) -> list[str]:
    return [s.to_json() for s in held_out_states(config)]


@dataclass(frozen=True)
class Rollout:
    """States before each control, the controls executed, and whether the task succeeded."""

    states: list[str]
    controls: list[Control]
    success: bool


def rollout(
    config: WorldConfig, initial_json: str, act: Actor, *, stop_on_success: bool = True
) -> Rollout:
    """Run `act` from the initial state for up to `config.horizon` steps."""
    world = SingulationWorld(config)
    world.reset_to(SceneState.from_json(initial_json))
    states: list[str] = []
    controls: list[Control] = []
    success = world.is_success()
    for _ in range(config.horizon):
        if success and stop_on_success:
            break
        state = world.state()
        rot, ext = act(state)
        control = (float(np.clip(rot, -1.0, 1.0)), float(np.clip(ext, -1.0, 1.0)))
        states.append(state.to_json())
        controls.append(control)
        world.step(np.array(control))
        success = world.is_success()
    return Rollout(states, controls, success)
