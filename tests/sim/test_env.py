from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lfd_study.sim
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.env import SingulationEnv
from lfd_study.sim.state import SceneState


def test_check_env_passes_with_every_render_mode() -> None:
    # Made through the registry, the env has a spec, so check_env also tries the other
    # render modes it declares.
    env = gym.make(lfd_study.sim.ENV_ID, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)


def test_registered_id_makes_the_env() -> None:
    env = gym.make(lfd_study.sim.ENV_ID)
    obs, info = env.reset(seed=0)
    assert obs.shape == (64, 64)
    assert env.spec is not None
    assert env.spec.max_episode_steps == WorldConfig().horizon
    assert isinstance(info["state"], SceneState)


def test_seeded_resets_repeat(config: WorldConfig) -> None:
    env = SingulationEnv(config)
    _, a = env.reset(seed=5)
    _, b = env.reset(seed=5)
    _, c = env.reset(seed=6)
    assert a["state"] == b["state"] != c["state"]


def test_reset_from_a_stored_state(config: WorldConfig, initial_state: SceneState) -> None:
    env = SingulationEnv(config)
    _obs, info = env.reset(options={"state": initial_state})
    assert info["state"] == initial_state
    assert info["success"] is False
    _obs2, _, terminated, truncated, info2 = env.step(np.array([0.0, 1.0], dtype=np.float32))
    assert info2["state"].step == 1
    assert not terminated
    assert not truncated
    with pytest.raises(TypeError):
        env.reset(options={"state": initial_state.to_dict()})


def test_horizon_truncates(initial_state: SceneState) -> None:
    env = SingulationEnv(WorldConfig(horizon=3))
    env.reset(options={"state": initial_state})
    flags = [env.step(np.zeros(2, dtype=np.float32))[3] for _ in range(3)]
    assert flags == [False, False, True]


def test_render_returns_rgb(initial_state: SceneState) -> None:
    env = SingulationEnv(render_mode="rgb_array", render_size=128)
    env.reset(options={"state": initial_state})
    frame = env.render()
    assert frame is not None
    assert frame.shape == (128, 128, 3)
    assert SingulationEnv().render() is None
