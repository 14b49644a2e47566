from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lfd_study
import lfd_study.sim
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.env import OBS_TYPES, SingulationEnv
from lfd_study.sim.render import render_policy_view
from lfd_study.sim.state import SceneState
from lfd_study.sim.state_vector import state_feature_names


@pytest.mark.parametrize("obs_type", OBS_TYPES)
# the state vector has no physical bound (object angles accumulate), hence ±inf
@pytest.mark.filterwarnings("ignore:.*Box observation space m.*:UserWarning")
def test_check_env_passes_with_every_obs_type_and_render_mode(obs_type: str) -> None:
    # Made through the registry, the env has a spec, so check_env also tries the other
    # render modes it declares.
    env = gym.make(lfd_study.sim.ENV_ID, render_mode="rgb_array", obs_type=obs_type)
    check_env(env.unwrapped, skip_render_check=False)


def test_registered_id_makes_the_env() -> None:
    env = gym.make(lfd_study.sim.ENV_ID)
    obs, info = env.reset(seed=0)
    assert obs.shape == (64, 64, 1)
    assert obs.dtype == np.uint8
    assert env.spec is not None
    assert env.spec.max_episode_steps == WorldConfig().horizon == lfd_study.ENV_MAX_EPISODE_STEPS
    assert isinstance(info["state"], SceneState)
    np.testing.assert_array_equal(obs[:, :, 0], render_policy_view(info["state"], WorldConfig()))


def test_importing_only_the_package_registers_the_env() -> None:
    # a fresh interpreter: nothing but gymnasium and the package root imported
    code = (
        "import gymnasium, lfd_study, sys\n"
        "assert 'lfd_study.sim' not in sys.modules\n"
        "for t in ('pixels', 'state', 'pixels_state'):\n"
        "    env = gymnasium.make('lfd_study/Singulation-v0', obs_type=t)\n"
        "    obs, _ = env.reset(seed=0)\n"
        "    assert env.observation_space.contains(obs), t\n"
        "print('ok')\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


def test_state_observation_is_the_documented_vector(initial_state: SceneState) -> None:
    env = SingulationEnv(obs_type="pixels_state")
    obs, _ = env.reset(options={"state": initial_state})
    vector = obs["state"]
    names = state_feature_names(len(initial_state.objects))
    assert vector.shape == (len(names),)
    assert vector[names.index("robot_extension")] == np.float32(initial_state.robot.extension)
    assert vector[names.index("object_1_angle")] == np.float32(initial_state.objects[1].angle)
    with pytest.raises(ValueError, match="obs_type"):
        SingulationEnv(obs_type="rgb")


def test_stable_baselines3_ppo_trains_on_the_pixels() -> None:
    # A smoke run: CnnPolicy takes the channel-last image without a wrapper.
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    env = gym.make(lfd_study.sim.ENV_ID, obs_type="pixels", max_episode_steps=8)
    model = PPO("CnnPolicy", env, n_steps=16, batch_size=8, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=16)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))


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
