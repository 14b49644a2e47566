"""(observation, control) pairs as whole arrays, grouped by trajectory.

Observations are binary policy views kept as uint8 {0, 1} arrays (R × R bytes a frame:
6 000 frames at 64 px are 24 MB), controls are normalised to [-1, 1]² (rotation,
extension). Training indexes these arrays with tensors of indices, never per sample in
Python. Each pair remembers its trajectory so that validation splits hold out whole
trajectories: consecutive frames are nearly identical, and a frame-level split would
measure memorisation rather than generalisation.

This module knows nothing of the simulator; `observations.py` renders `SceneState`s into
a `Dataset`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, eq=False)
class Dataset:
    """Labelled pairs; `world` is the `WorldConfig.to_dict()` the images were rendered for.

    Identity equality (`eq=False`): comparing arrays field by field has no single answer.
    """

    observations: NDArray[np.uint8]
    controls: NDArray[np.float32]
    trajectory_ids: NDArray[np.int64]
    n_trajectories: int
    world: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        obs, ctl, ids = self.observations, self.controls, self.trajectory_ids
        if obs.dtype != np.uint8 or obs.ndim != 3 or obs.shape[1] != obs.shape[2]:
            raise ValueError(f"observations must be uint8 (N, R, R), got {obs.dtype} {obs.shape}")
        if ctl.dtype != np.float32 or ctl.shape != (obs.shape[0], 2):
            raise ValueError(f"controls must be float32 (N, 2), got {ctl.dtype} {ctl.shape}")
        if ids.dtype != np.int64 or ids.shape != (obs.shape[0],):
            raise ValueError(f"trajectory_ids must be int64 (N,), got {ids.dtype} {ids.shape}")
        if obs.size and obs.max() > 1:
            raise ValueError("observations must be binary {0, 1}")
        if ctl.size and (not np.isfinite(ctl).all() or np.abs(ctl).max() > 1.0):
            raise ValueError("controls must be finite and normalised to [-1, 1]")
        if ids.size and (ids.min() < 0 or ids.max() >= self.n_trajectories):
            raise ValueError("trajectory ids out of range")

    @property
    def resolution(self) -> int:
        return int(self.observations.shape[1])

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    @classmethod
    def empty(cls, resolution: int, world: Mapping[str, Any] | None = None) -> Dataset:
        return cls(
            np.zeros((0, resolution, resolution), np.uint8),
            np.zeros((0, 2), np.float32),
            np.zeros(0, np.int64),
            0,
            world,
        )

    @classmethod
    def from_trajectories(
        cls,
        trajectories: Sequence[tuple[NDArray[np.uint8], NDArray[np.float32]]],
        world: Mapping[str, Any] | None = None,
        resolution: int | None = None,
    ) -> Dataset:
        """One (observations (T, R, R), controls (T, 2)) pair of arrays per trajectory.

        A trajectory whose labels were all dropped still counts as a trajectory (the paper
        counts demonstrations, not pairs).
        """
        if not trajectories:
            if resolution is None:
                raise ValueError("an empty dataset needs a resolution")
            return cls.empty(resolution, world)
        obs = np.concatenate([o for o, _ in trajectories]).astype(np.uint8, copy=False)
        ctl = np.concatenate([c for _, c in trajectories]).astype(np.float32, copy=False)
        ids = np.concatenate(
            [np.full(len(o), i, np.int64) for i, (o, _) in enumerate(trajectories)]
        )
        return cls(obs, ctl.reshape(-1, 2), ids, len(trajectories), world)

    def select_trajectories(self, which: NDArray[np.int64]) -> Dataset:
        """The pairs of the given trajectories, renumbered 0..len(which)-1 in that order."""
        remap = np.full(max(self.n_trajectories, 1), -1, np.int64)
        remap[which] = np.arange(len(which))
        mask = remap[self.trajectory_ids] >= 0
        return Dataset(
            self.observations[mask],
            self.controls[mask],
            remap[self.trajectory_ids[mask]],
            len(which),
            self.world,
        )

    def split_by_trajectory(
        self, validation_fraction: float, rng: np.random.Generator
    ) -> tuple[Dataset, Dataset | None]:
        """(train, validation) holding out whole trajectories; `None` when too few exist."""
        n_val = round(validation_fraction * self.n_trajectories)
        if validation_fraction <= 0.0 or self.n_trajectories < 2:
            return self, None
        n_val = min(max(n_val, 1), self.n_trajectories - 1)
        order = rng.permutation(self.n_trajectories).astype(np.int64)
        val = self.select_trajectories(np.sort(order[:n_val]))
        train = self.select_trajectories(np.sort(order[n_val:]))
        if len(val) == 0 or len(train) == 0:
            return self, None
        return train, val
