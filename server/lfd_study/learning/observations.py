"""From `SceneState`s to the binary arrays a policy sees, and back to the rollout `Policy`.

This is the one place where learning meets the simulator's renderer: everything
downstream (datasets, training, the network) works on uint8 {0, 1} arrays.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from lfd_study.learning.dataset import Dataset
from lfd_study.learning.policies import ImagePolicy
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.render import render_policy_views
from lfd_study.sim.rollout import Control
from lfd_study.sim.state import SceneState


def render_observations(
    states: Sequence[SceneState], config: WorldConfig, resolution: int
) -> NDArray[np.uint8]:
    """(len(states), R, R) uint8 in {0, 1} (the renderer draws {0, 255})."""
    return render_policy_views(states, config, resolution, value=1)


def labelled_arrays(
    states: Sequence[SceneState],
    controls: Sequence[NDArray[np.floating] | None],
    config: WorldConfig,
    resolution: int,
) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """Observations and controls of the labelled states only (unlabelled ones dropped)."""
    if len(states) != len(controls):
        raise ValueError(f"{len(states)} states but {len(controls)} controls")
    keep = [i for i, u in enumerate(controls) if u is not None]
    obs = render_observations([states[i] for i in keep], config, resolution)
    ctl = np.zeros((len(keep), 2), np.float32)
    for row, i in enumerate(keep):
        u = controls[i]
        assert u is not None
        ctl[row] = np.clip(np.asarray(u, dtype=np.float64).reshape(2), -1.0, 1.0)
    return obs, ctl


def dataset_from_states(
    trajectories: Sequence[tuple[Sequence[SceneState], Sequence[NDArray[np.floating] | None]]],
    config: WorldConfig,
    resolution: int,
) -> Dataset:
    """A `Dataset` of (state visited, control) pairs, one entry per trajectory."""
    arrays = [labelled_arrays(s, u, config, resolution) for s, u in trajectories]
    return Dataset.from_trajectories(arrays, world=config.to_dict(), resolution=resolution)


class StatePolicy:
    """An `ImagePolicy` behind the rollout loop's `Policy` face: renders, then predicts.

    `select_actions` is what batched evaluation and rollouts use: one forward pass for many
    worlds. Controls come back as float64 normalised [-1, 1]² arrays, as the world takes.
    A trained policy is a function of the image alone, so `reset` has nothing to forget.
    """

    def __init__(self, policy: ImagePolicy, config: WorldConfig) -> None:
        self.policy = policy
        self.config = config
        self.resolution = policy.config.resolution

    def reset(self) -> None:
        """Stateless: nothing to forget between episodes."""

    @property
    def nbytes(self) -> int:
        return self.policy.nbytes

    def select_actions(self, states: Sequence[SceneState]) -> NDArray[np.float64]:
        if not states:
            return np.zeros((0, 2))
        obs = render_observations(states, self.config, self.resolution)
        return self.policy.predict(obs).astype(np.float64)

    def select_action(self, state: SceneState) -> Control:
        control: Control = self.select_actions([state])[0]
        return control
