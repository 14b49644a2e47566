"""`SingulationEnv`: the Gymnasium face of the singulation world.

Registered as ``lfd_study/Singulation-v0`` by ``import lfd_study`` (and by ``lfd_study.sim``).
Observation (``obs_type``):
- ``"pixels"`` (default): the binary overhead image of `render.render_policy_view`, uint8,
  shape (res, res, 1), values {0, 255} — channel-last with its channel dimension, so
  Stable-Baselines3's ``CnnPolicy`` (which transposes channel-last images itself) and
  imitation take it without a wrapper;
- ``"state"``: `sim.state_vector.state_vector` (float32: joints, gripper, object poses);
- ``"pixels_state"``: a Dict of both (``MultiInputPolicy``).
Action: Box(-1, 1, (2,)) normalised (rotation, extension), scaled by the config's
`ControlBounds`. Reward: 1 on the step an object becomes singulated, which also terminates
the episode; the horizon truncates it. `info` carries the full `SceneState` ("state") and
"success".

Options of `reset`: {"state": SceneState} starts from a stored state; otherwise a fresh
initial state is drawn from `self.np_random` (seeded by `reset(seed=...)`).
Render modes: ``rgb_array`` (the colour view). No ``human`` mode: the project's OpenCV is
headless, and a window would be a second display path beside the browser's.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import sample_initial_state
from lfd_study.sim.render import render_color, render_policy_view
from lfd_study.sim.state import SceneState
from lfd_study.sim.state_vector import state_feature_names, state_vector
from lfd_study.sim.success import is_singulated
from lfd_study.sim.world import SingulationWorld

Observation = Any  # an image, a state vector or a dict of both, as `obs_type` says
Action = npt.NDArray[np.float32]
OBS_TYPES = ("pixels", "state", "pixels_state")


class SingulationEnv(gym.Env[Observation, Action]):
    """Push one of four objects clear of the others with a 2-DOF arm."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    def __init__(
        self,
        config: WorldConfig | None = None,
        render_mode: str | None = None,
        render_size: int = 512,
        obs_type: str = "pixels",
    ) -> None:
        self.config = config if config is not None else WorldConfig()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unsupported render_mode {render_mode!r}")
        if obs_type not in OBS_TYPES:
            raise ValueError(f"unsupported obs_type {obs_type!r}; one of {', '.join(OBS_TYPES)}")
        self.render_mode = render_mode
        self.render_size = render_size
        self.obs_type = obs_type
        self.metadata = {**self.metadata, "render_fps": self.config.control_hz}
        res = self.config.policy_resolution
        pixels = gym.spaces.Box(0, 255, shape=(res, res, 1), dtype=np.uint8)
        n_state = len(state_feature_names(self.config.n_objects))
        state = gym.spaces.Box(-np.inf, np.inf, shape=(n_state,), dtype=np.float32)
        spaces: dict[str, gym.Space[Any]] = {
            "pixels": pixels,
            "state": state,
            "pixels_state": gym.spaces.Dict({"pixels": pixels, "state": state}),
        }
        self.observation_space = spaces[obs_type]
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.world = SingulationWorld(self.config)
        self._state: SceneState | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Observation, dict[str, Any]]:
        super().reset(seed=seed)
        stored = (options or {}).get("state")
        if stored is None:
            state = sample_initial_state(self.config, self.np_random)
        elif isinstance(stored, SceneState):
            state = stored
        else:
            raise TypeError("options['state'] must be a SceneState")
        self.world.reset_to(state)
        self._state = state
        return self._get_obs(), self._get_info(self.world.is_success())

    def step(self, action: Action) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        self.world.step(action)
        self._state = self.world.state()
        success = is_singulated(self._state, self.config)
        truncated = self._state.step >= self.config.horizon and not success
        return self._get_obs(), float(success), success, truncated, self._get_info(success)

    def render(self) -> npt.NDArray[np.uint8] | None:
        if self.render_mode is None or self._state is None:
            return None
        return render_color(self._state, self.config, self.render_size)

    @property
    def state(self) -> SceneState:
        """The current scene state."""
        if self._state is None:
            raise RuntimeError("call reset() first")
        return self._state

    def _get_obs(self) -> Observation:
        if self.obs_type == "state":
            return state_vector(self.state)
        pixels = render_policy_view(self.state, self.config)[:, :, None]
        if self.obs_type == "pixels":
            return pixels
        return {"pixels": pixels, "state": state_vector(self.state)}

    def _get_info(self, success: bool) -> dict[str, Any]:
        return {"state": self.state, "success": success}
