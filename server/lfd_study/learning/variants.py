"""Observation variants for `lfd-study ablate`: a richer image and the exact state vector.

The product's policy sees a binary overhead image in which the gripper tip is a blob like
the objects. Two variants ask whether perception is what fails RC:

- `RichViewFitter`: the same CNN on the binary view with the arm drawn as a line from
  its base to the tip, so that the joint angles are visible and the tip is told apart
  from the objects by the link attached to it;
- `StateFitter`: a small MLP on the exact state (object poses and sizes, joint angles,
  tip position). It needs no perception at all, so an RC gap that survives it is a gap
  of sampling and labels, not of vision.

Both answer `PolicyFitter`'s interface, so the curve runner treats them like the CNN.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from lfd_study.learning.dataset import Dataset
from lfd_study.learning.loops import Aggregate, Policy
from lfd_study.learning.observations import StatePolicy, render_observations
from lfd_study.learning.policies import CnnPolicy
from lfd_study.learning.singulation import CnnFitter, Trajectory
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.rollout import Control
from lfd_study.sim.state import SceneState


def render_rich(
    states: Sequence[SceneState], config: WorldConfig, resolution: int
) -> NDArray[np.uint8]:
    """The binary policy view plus a 1-px line for the arm (base to tip), values {0, 1}."""
    images = render_observations(states, config, resolution)
    scale = resolution / config.table_size_cm
    bx, by = config.base_position_cm
    base = (int(bx * scale), int(resolution - by * scale))
    for image, state in zip(images, states, strict=True):
        tx, ty = state.robot.gripper_position
        cv2.line(image, base, (int(tx * scale), int(resolution - ty * scale)), 1, 1, cv2.LINE_8)
    return images


class RichStatePolicy(StatePolicy):
    """A CNN policy that sees `render_rich` images."""

    def select_actions(self, states: Sequence[SceneState]) -> NDArray[np.float64]:
        if not states:
            return np.zeros((0, 2))
        return self.policy.predict(render_rich(states, self.config, self.resolution)).astype(
            np.float64
        )


class RichViewFitter(CnnFitter):
    """The CNN trained and rolled out on the rich view."""

    def _arrays(self, trajectory: Trajectory) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        cached = self._cache.get(id(trajectory))
        if cached is None or cached[0] is not trajectory:
            keep = [i for i, u in enumerate(trajectory.controls) if u is not None]
            obs = render_rich(
                [trajectory.states[i] for i in keep], self.config, self.preset.resolution
            )
            ctl = np.array(
                [np.clip(np.asarray(trajectory.controls[i], np.float64), -1, 1) for i in keep],
                np.float32,
            ).reshape(-1, 2)
            cached = (trajectory, obs, ctl)
            self._cache[id(trajectory)] = cached
        return cached[1], cached[2]

    def fit(
        self, data: Aggregate[SceneState, Control], warm_start: Policy[SceneState, Control] | None
    ) -> StatePolicy:
        fitted = super().fit(data, warm_start)
        assert isinstance(fitted.policy, CnnPolicy)
        return RichStatePolicy(fitted.policy, self.config)


def state_features(states: Sequence[SceneState], config: WorldConfig) -> NDArray[np.float32]:
    """Per object: centre, (cos, sin) of its angle, circumscribed radius; then the joints
    and the tip. Lengths in table widths, angles in radians."""
    size = config.table_size_cm
    rows = []
    for state in states:
        row: list[float] = []
        for obj in state.objects:
            radius = max(math.hypot(x, y) for x, y in obj.vertices)
            row += [obj.position[0] / size, obj.position[1] / size]
            row += [math.cos(obj.angle), math.sin(obj.angle), radius / size]
        tip = state.robot.gripper_position
        row += [state.robot.rotation, state.robot.extension / size, tip[0] / size, tip[1] / size]
        rows.append(row)
    return np.asarray(rows, np.float32)


@dataclass(frozen=True)
class StateConfig:
    """The MLP's recipe (Adam, fixed epochs, last weights): not a product preset."""

    name: str = "state-mlp"
    hidden: int = 256
    epochs: int = 150
    batch_size: int = 200
    learning_rate: float = 1e-3
    selection: str = "last"
    test_fraction: float = 0.0
    validation_fraction: float = 0.0
    resolution: int = 32  # unused: only for `PolicyFitter`'s bookkeeping


@dataclass(frozen=True)
class StateMetadata:
    epochs: int
    train_seconds: float


class StateMlpPolicy:
    """The exact-state MLP as a state-level policy (one forward pass per batch)."""

    def __init__(self, net: nn.Module, config: WorldConfig, metadata: StateMetadata) -> None:
        self.net = net.eval()
        self.config = config
        self.metadata = metadata

    def reset(self) -> None:
        """A function of the state alone: nothing to forget."""

    def select_actions(self, states: Sequence[SceneState]) -> NDArray[np.float64]:
        if not states:
            return np.zeros((0, 2))
        with torch.inference_mode():
            x = torch.from_numpy(state_features(states, self.config))
            out: NDArray[np.float64] = self.net(x).numpy().astype(np.float64)
            return out

    def select_action(self, state: SceneState) -> Control:
        control: Control = self.select_actions([state])[0]
        return control


class StateFitter:
    """Fits the exact-state MLP to the aggregate's (state, label) pairs."""

    def __init__(self, config: WorldConfig, seed: int, recipe: StateConfig | None = None) -> None:
        self.config = config
        self.seed = seed
        self.recipe = recipe or StateConfig()
        self.preset = self.recipe
        self.last_dataset: Dataset | None = None

    def signature(self) -> str:
        return f"StateFitter/{self.recipe!r}/{self.seed}"

    def fit(
        self, data: Aggregate[SceneState, Control], warm_start: Policy[SceneState, Control] | None
    ) -> StateMlpPolicy:
        started = time.perf_counter()
        self.last_dataset = None
        pairs = data.pairs()
        x = torch.from_numpy(state_features([s for s, _ in pairs], self.config))
        y = torch.from_numpy(np.asarray([u for _, u in pairs], np.float32).reshape(-1, 2))
        generator = torch.Generator().manual_seed(self.seed)
        r = self.recipe
        if isinstance(warm_start, StateMlpPolicy):
            net = copy.deepcopy(warm_start.net).train()
        else:
            torch.manual_seed(self.seed)
            net = nn.Sequential(
                nn.Linear(x.shape[1], r.hidden),
                nn.ReLU(),
                nn.Linear(r.hidden, r.hidden),
                nn.ReLU(),
                nn.Linear(r.hidden, 2),
                nn.Tanh(),
            )
        optimiser = torch.optim.Adam(net.parameters(), lr=r.learning_rate)
        for _ in range(r.epochs):
            order = torch.randperm(len(x), generator=generator)
            for start in range(0, len(x), r.batch_size):
                idx = order[start : start + r.batch_size]
                loss = (0.5 * (net(x[idx]) - y[idx]).square()).mean()
                optimiser.zero_grad(set_to_none=True)
                loss.backward()
                optimiser.step()
        return StateMlpPolicy(
            net, self.config, StateMetadata(r.epochs, time.perf_counter() - started)
        )
