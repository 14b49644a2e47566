"""How a study sets the simulator up: the world config its protocol's settings describe and
the initial states it draws. Kept in one small module so the engine stays sim-agnostic (the
robot's rollouts themselves run in `study.robots`, through `sim.rollout`)."""

from __future__ import annotations

from lfd_study.sim.config import ControlBounds, WorldConfig
from lfd_study.sim.initial_states import STATE_SET_VERSION, held_out_states, training_state
from lfd_study.study.errors import Conflict
from lfd_study.study.protocol_settings import Settings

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
