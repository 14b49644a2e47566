from __future__ import annotations

import numpy as np
import pytest

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import ObjectState, RobotState, SceneState
from lfd_study.sim.success import (
    is_singulated,
    is_singulated_centers,
    min_clearances,
    singulated_batch,
    singulated_objects,
)

SQUARE = ((-2.0, -2.0), (2.0, -2.0), (2.0, 2.0), (-2.0, 2.0))


def scene(*centers: tuple[float, float]) -> SceneState:
    objects = tuple(ObjectState(vertices=SQUARE, position=c, angle=0.0) for c in centers)
    robot = RobotState(rotation=0.0, extension=25.0, gripper_position=(60.0, 25.0))
    return SceneState(step=0, robot=robot, objects=objects)


def test_tight_cluster_is_not_singulated() -> None:
    state = scene((50, 50), (59, 50), (50, 59), (59, 59))
    assert not is_singulated(state, WorldConfig())
    assert min_clearances(state) == pytest.approx([9.0] * 4)


def test_one_object_far_away_is_singulated() -> None:
    state = scene((50, 50), (59, 50), (50, 59), (80, 80))
    assert is_singulated(state, WorldConfig())
    assert singulated_objects(state, WorldConfig()) == [3]


def test_exactly_the_success_distance_counts() -> None:
    state = scene((50, 50), (59, 50), (68, 50), (78, 50))
    assert is_singulated(state, WorldConfig())
    assert singulated_objects(state, WorldConfig()) == [3]


def test_two_pairs_apart_is_not_singulated() -> None:
    # Every object has a close partner, although the pairs are far apart.
    state = scene((20, 20), (25, 20), (80, 80), (85, 80))
    assert not is_singulated(state, WorldConfig())


def test_success_distance_is_configurable() -> None:
    state = scene((50, 50), (59, 50), (50, 59), (59, 59))
    assert is_singulated(state, WorldConfig(success_distance_cm=8.0))
    assert np.all(min_clearances(state) < 10.0)


def test_batched_predicate_agrees_with_the_scalar_one() -> None:
    """Random scenes and scenes with a pair at exactly the threshold distance."""
    rng = np.random.default_rng(3)
    scenes = [rng.uniform(40.0, 70.0, (4, 2)) for _ in range(500)]
    for centers in scenes[:50]:
        centers[1] = centers[0] + np.array([10.0, 0.0])  # exactly 10 cm: counts as far
    batch = singulated_batch(np.stack(scenes), 10.0)
    expected = [is_singulated_centers([tuple(c) for c in s], 10.0) for s in scenes]
    assert batch.tolist() == expected
    assert 0 < sum(expected) < len(expected)
