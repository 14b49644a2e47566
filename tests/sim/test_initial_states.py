from __future__ import annotations

import math

import numpy as np
import pytest

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import (
    is_strictly_convex,
    penetration_depth,
    point_polygon_distance,
    polygon_distance,
    world_vertices,
)
from lfd_study.sim.initial_states import (
    STATE_SET_VERSION,
    benchmark_states,
    held_out_states,
    sample_initial_state,
    training_states,
)
from lfd_study.sim.state import SceneState
from lfd_study.sim.success import is_singulated

TOUCHING_CM = 0.05


def _connected(polygons: list[np.ndarray]) -> bool:
    reached, frontier = {0}, [0]
    while frontier:
        i = frontier.pop()
        for j in range(len(polygons)):
            if j not in reached and polygon_distance(polygons[i], polygons[j]) <= TOUCHING_CM:
                reached.add(j)
                frontier.append(j)
    return len(reached) == len(polygons)


def test_a_thousand_initial_piles_are_connected_unsingulated_and_valid(
    config: WorldConfig,
) -> None:
    low, high = config.vertex_range
    tip_offsets = []
    for seed in range(1000):
        state = sample_initial_state(config, np.random.default_rng(seed))
        polygons = [world_vertices(o) for o in state.objects]
        assert len(polygons) == config.n_objects
        assert _connected(polygons), seed
        assert not is_singulated(state, config), seed
        for i, polygon in enumerate(polygons):
            assert low <= len(polygon) <= high
            assert is_strictly_convex(polygon)
            assert polygon.min() > 0.0
            assert polygon.max() < config.table_size_cm
            for other in polygons[i + 1 :]:
                assert penetration_depth(polygon, other) == 0.0
            tip = np.asarray(state.robot.gripper_position)
            assert point_polygon_distance(tip, polygon) > config.gripper_radius_cm
        tip_offsets.append(np.mean(state.centers, axis=0) - config.cluster_center_cm)
    # The pile's centroid is the truncated Gaussian's draw: within the truncation disc,
    # and with the per-axis standard deviation of a Gaussian truncated at radius c·σ,
    # σ·sqrt(1 − a·e^−a / (1 − e^−a)) with a = c²/2 (0.68 σ at c = 1.5).
    offsets = np.asarray(tip_offsets)
    limit = config.cluster_max_offset_sigmas * config.cluster_spread_cm
    assert np.hypot(offsets[:, 0], offsets[:, 1]).max() <= limit + 1e-9
    a = config.cluster_max_offset_sigmas**2 / 2.0
    expected = config.cluster_spread_cm * math.sqrt(1.0 - a * math.exp(-a) / (1.0 - math.exp(-a)))
    spread = np.std(offsets, axis=0)
    assert np.all(np.abs(spread - expected) < 0.12 * expected), (spread, expected)


def test_object_sizes_are_about_ten_centimetres(config: WorldConfig) -> None:
    state = sample_initial_state(config, np.random.default_rng(0))
    for obj in state.objects:
        polygon = np.asarray(obj.vertices)
        diameter = max(math.dist(a, b) for a in polygon for b in polygon)
        assert 8.0 < diameter < 12.5


def test_sampling_uses_only_the_given_generator(config: WorldConfig) -> None:
    a = sample_initial_state(config, np.random.default_rng(42))
    np.random.seed(0)
    b = sample_initial_state(config, np.random.default_rng(42))
    assert a == b


def test_state_sets_are_fixed_sized_and_disjoint(config: WorldConfig) -> None:
    held_out, benchmark = held_out_states(config), benchmark_states(config)
    training = training_states(config, seed=0, n=100) + training_states(config, seed=1, n=100)
    assert len(held_out) == 30
    assert len(benchmark) == 200
    keys = [s.to_json() for s in held_out + benchmark + training]
    assert len(set(keys)) == len(keys)
    assert isinstance(STATE_SET_VERSION, str)
    assert STATE_SET_VERSION


def test_state_sets_are_reproducible(config: WorldConfig) -> None:
    assert training_states(config, seed=3, n=5) == training_states(config, seed=3, n=5)
    assert training_states(config, seed=3, n=5)[4] == training_states(config, seed=3, n=8)[4]
    assert [SceneState.from_json(s.to_json()) for s in held_out_states(config)] == (
        held_out_states(config)
    )


def test_negative_seeds_are_rejected(config: WorldConfig) -> None:
    with pytest.raises(ValueError, match="non-negative"):
        training_states(config, seed=-1, n=1)
