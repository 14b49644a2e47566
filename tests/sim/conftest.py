"""Shared fixtures of the simulator tests."""

from __future__ import annotations

import pytest

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import held_out_states
from lfd_study.sim.state import SceneState


@pytest.fixture(scope="session")
def config() -> WorldConfig:
    return WorldConfig()


@pytest.fixture(scope="session")
def initial_state(config: WorldConfig) -> SceneState:
    return held_out_states(config)[0]
