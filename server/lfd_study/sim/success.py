"""The task's success predicate (paper IV-C): some object's centre is at least
`success_distance_cm` from every other object's centre."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import SceneState


def min_clearances(state: SceneState) -> npt.NDArray[np.float64]:
    """For each object, the distance from its centre to the nearest other centre."""
    centers = np.asarray(state.centers, dtype=np.float64)
    diff = centers[:, None, :] - centers[None, :, :]
    distances = np.sqrt((diff**2).sum(axis=2))
    np.fill_diagonal(distances, np.inf)
    return np.asarray(distances.min(axis=1))


def singulated_objects(state: SceneState, config: WorldConfig) -> list[int]:
    """Indices of the objects that are singulated."""
    clearances = min_clearances(state)
    return [int(i) for i in np.flatnonzero(clearances >= config.success_distance_cm)]


def is_singulated_centers(centers: Sequence[tuple[float, float]], distance: float) -> bool:
    """The predicate on bare centres (squared distances, plain loops: the hot loop)."""
    limit = distance * distance
    for i, (xi, yi) in enumerate(centers):
        for j, (xj, yj) in enumerate(centers):
            if j != i:
                dx, dy = xi - xj, yi - yj
                if dx * dx + dy * dy < limit:
                    break
        else:
            return True
    return False


def singulated_batch(centers: npt.ArrayLike, distance: float) -> npt.NDArray[np.bool_]:
    """The predicate for many scenes at once: `centers` (B, N, 2) -> (B,) bool.

    The same squared distances as `is_singulated_centers`, elementwise in float64, so the
    two agree exactly; batched rollouts use this one.
    """
    c: npt.NDArray[np.float64] = np.asarray(centers, dtype=np.float64)
    dx = c[:, :, None, 0] - c[:, None, :, 0]
    dy = c[:, :, None, 1] - c[:, None, :, 1]
    far: npt.NDArray[np.bool_] = dx**2 + dy**2 >= distance * distance
    n = c.shape[1]
    far[:, np.arange(n), np.arange(n)] = True
    return np.asarray(np.any(np.all(far, axis=2), axis=1))


def is_singulated(state: SceneState, config: WorldConfig) -> bool:
    """Whether at least one object is singulated."""
    return is_singulated_centers(state.centers, config.success_distance_cm)
