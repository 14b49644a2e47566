"""The singulation simulator: world, state, renderers, initial-state sets and a Gym env.

`import lfd_study` (and so this package) registers the Gymnasium id `lfd_study/Singulation-v0`.
"""

from __future__ import annotations

# the Gym registration lives in the package root (`import lfd_study` does it)
from lfd_study import ENV_ID
from lfd_study.sim.config import ControlBounds, WorldConfig
from lfd_study.sim.env import SingulationEnv
from lfd_study.sim.initial_states import (
    STATE_SET_VERSION,
    benchmark_states,
    held_out_states,
    sample_initial_state,
    training_states,
)
from lfd_study.sim.render import render_color, render_policy_view
from lfd_study.sim.state import ObjectState, RobotState, SceneState
from lfd_study.sim.success import is_singulated, min_clearances
from lfd_study.sim.world import SingulationWorld

__all__ = [
    "ENV_ID",
    "STATE_SET_VERSION",
    "ControlBounds",
    "ObjectState",
    "RobotState",
    "SceneState",
    "SingulationEnv",
    "SingulationWorld",
    "WorldConfig",
    "benchmark_states",
    "held_out_states",
    "is_singulated",
    "min_clearances",
    "render_color",
    "render_policy_view",
    "sample_initial_state",
    "training_states",
]
