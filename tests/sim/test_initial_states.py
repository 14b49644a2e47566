from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from lfd_study.sim import initial_states
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import (
    inverse_kinematics,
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
from lfd_study.sim.reach import is_reachable
from lfd_study.sim.spread import realised_spread
from lfd_study.sim.state import SceneState
from lfd_study.sim.state_sets import (
    STATE_SETS,
    V2,
    V3,
    V4,
    V5,
    GaussianPlacement,
    JointSpacePlacement,
    ReachPlacement,
    RingPlacement,
    StateSetSpec,
)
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


@pytest.mark.parametrize(
    ("spec", "n"),
    [(V2, 1000), (V3, 300), (V4, 60), (V5, 60)],
    ids=["v2", "v3", "v4", "v5"],
)
def test_initial_piles_are_connected_unsingulated_and_valid(
    config: WorldConfig, spec: object, n: int
) -> None:
    assert spec in STATE_SETS.values()
    low, high = config.vertex_range
    states = []
    for seed in range(n):
        state = sample_initial_state(config, np.random.default_rng(seed), spec)  # type: ignore[arg-type]
        states.append(state)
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
    spread = realised_spread(config, states, spec)  # type: ignore[arg-type]
    assert spread["states"] == n
    assert spread["state_set_version"] == spec.version  # type: ignore[attr-defined]
    # Every start leaves the gripper time to reach the pile and push (30 steps; the
    # supervisor's pushes take 10-25) within the horizon.
    assert spread["steps_to_nearest_object"]["max"] <= config.horizon - 30


def test_v2_realised_spread_is_the_truncated_gaussian(config: WorldConfig) -> None:
    # The pile's centroid is the truncated Gaussian's draw: within the truncation disc,
    # and with the per-axis standard deviation of a Gaussian truncated at radius c·σ,
    # σ·sqrt(1 − a·e^−a / (1 − e^−a)) with a = c²/2 (0.68 σ at c = 1.5).
    placement = V2.placement
    assert isinstance(placement, GaussianPlacement)
    states = [sample_initial_state(config, np.random.default_rng(s), V2) for s in range(1000)]
    offsets = np.array([np.mean(s.centers, axis=0) for s in states]) - placement.centre_cm
    limit = placement.max_offset_sigmas * placement.spread_cm
    assert np.hypot(offsets[:, 0], offsets[:, 1]).max() <= limit + 1e-9
    a = placement.max_offset_sigmas**2 / 2.0
    expected = placement.spread_cm * math.sqrt(1.0 - a * math.exp(-a) / (1.0 - math.exp(-a)))
    report = realised_spread(config, states, V2)
    assert report["configured"]["expected_sd_cm"] == pytest.approx(expected)
    spread = np.array([report["pile_centre_cm"]["sd_x"], report["pile_centre_cm"]["sd_y"]])
    assert np.allclose(spread, np.std(offsets, axis=0))
    assert np.all(np.abs(spread - expected) < 0.12 * expected), (spread, expected)


def test_v3_realised_spread_fills_its_configured_ranges(config: WorldConfig) -> None:
    placement = V3.placement
    assert isinstance(placement, ReachPlacement)
    states = [sample_initial_state(config, np.random.default_rng(s), V3) for s in range(300)]
    report = realised_spread(config, states, V3)
    assert report["configured"]["placement"]["kind"] == "ReachPlacement"
    limit = math.degrees(config.rotation_limits_rad[1])

    def within(key: str, low: float, high: float, cover: float) -> None:
        got = report[key]
        assert low - 1e-9 <= got["min"], (key, got)
        assert got["max"] <= high + 1e-9, (key, got)
        assert got["max"] - got["min"] >= cover * (high - low), (key, got)

    within(
        "start_rotation_deg",
        -(limit - placement.start_rotation_margin_deg),
        limit - placement.start_rotation_margin_deg,
        0.85,
    )
    within("start_extension_cm", *placement.start_extension_cm, 0.85)
    # The pile's centroid is its draw (the pile is centred on it before it is placed).
    within(
        "pile_bearing_deg",
        -(limit - placement.pile_bearing_margin_deg),
        limit - placement.pile_bearing_margin_deg,
        0.7,
    )
    within("pile_distance_cm", *placement.pile_distance_cm, 0.7)
    separations = [math.dist(np.mean(s.centers, axis=0), s.robot.gripper_position) for s in states]
    assert placement.separation_cm[0] - 1e-9 <= min(separations)
    assert max(separations) <= placement.separation_cm[1] + 1e-9
    # Piles in every direction: the bearing spreads as widely as the arm turns.
    assert report["pile_bearing_deg"]["sd"] > 0.3 * limit
    assert report["nearest_object_cm"]["min"] > 20.0


def test_v4_spreads_directions_evenly_and_keeps_piles_off_the_limits(config: WorldConfig) -> None:
    """v4's held-out piles: one joint-space direction in each 12° of the circle, at the
    configured offsets, of the smaller objects, clear of the workspace's boundary, and
    every one reachable with time left to push."""
    placement = V4.placement
    assert isinstance(placement, JointSpacePlacement)
    states = held_out_states(config, version=V4.version)
    report = realised_spread(config, states, V4)
    assert report["configured"]["placement"]["kind"] == "JointSpacePlacement"
    cells = np.floor(np.array(_directions(config, states)) / (360.0 / len(states)))
    assert sorted(cells.astype(int).tolist()) == list(range(len(states)))
    assert report["largest_direction_gap_deg"] < 2 * 360.0 / len(states)
    low, high = placement.steps
    assert low - 1e-6 <= report["pile_offset_steps"]["min"]
    assert report["pile_offset_steps"]["max"] <= high + 1e-6
    radius = placement.object_radius_cm
    jitter = config.object_radius_jitter
    assert radius * (1 - jitter) <= report["object_radius_cm"]["min"]
    assert report["object_radius_cm"]["max"] <= radius * (1 + jitter)
    for state in states:
        assert is_reachable(config, state, config.horizon - 40)
    _assert_clear_of_the_workspace_boundary(config, states, placement.boundary_clearance_cm)
    # Training streams draw the direction independently: not one per cell.
    training = training_states(config, 0, 30, version=V4.version)
    cells = np.floor(np.array(_directions(config, training)) / 12.0).astype(int)
    assert len(set(cells.tolist())) < 30


def test_v5_starts_at_one_pose_with_the_pile_on_a_ring_in_every_direction(
    config: WorldConfig,
) -> None:
    """v5's held-out piles: one fixed start, the pile's centre on the configured ring
    around the gripper, one heading in each 12° of the circle, the smaller objects, clear
    of the workspace's boundary, and every one reachable with time left to push."""
    placement = V5.placement
    assert isinstance(placement, RingPlacement)
    states = held_out_states(config, version=V5.version)
    report = realised_spread(config, states, V5)
    assert report["configured"]["placement"]["kind"] == "RingPlacement"
    assert {s.robot for s in states} == {states[0].robot}
    assert states[0].robot.extension == placement.start_extension_cm
    assert states[0].robot.rotation == math.radians(placement.start_rotation_deg)
    headings = []
    for state in states:
        offset = np.mean(state.centers, axis=0) - np.asarray(state.robot.gripper_position)
        headings.append(math.degrees(math.atan2(offset[1], offset[0])) % 360.0)
        assert placement.ring_cm[0] - 1e-9 <= math.hypot(*offset) <= placement.ring_cm[1] + 1e-9
        assert is_reachable(config, state, config.horizon - 40)
    cells = np.floor(np.array(headings) / (360.0 / len(states))).astype(int)
    assert sorted(cells.tolist()) == list(range(len(states)))
    assert report["largest_heading_gap_deg"] < 2 * 360.0 / len(states)
    radius, jitter = placement.object_radius_cm, config.object_radius_jitter
    assert radius * (1 - jitter) <= report["object_radius_cm"]["min"]
    assert report["object_radius_cm"]["max"] <= radius * (1 + jitter)
    _assert_clear_of_the_workspace_boundary(config, states, placement.boundary_clearance_cm)
    training = training_states(config, 0, 30, version=V5.version)
    assert {s.robot for s in training} == {states[0].robot}


def test_a_ring_that_cannot_hold_a_pile_is_an_error_not_a_hang(
    config: WorldConfig, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A ring wider than the workspace has no fitting pile in any direction: the bounded
    sampler says which spec and direction instead of looping forever."""
    monkeypatch.setattr(initial_states, "_RING_TRIES", 50)
    spec = StateSetSpec(
        "singulation-states-test-ring",
        RingPlacement(0.0, 52.5, (80.0, 81.0), 2.0, 3.0),
        pile_rotation_deg=180.0,
    )
    with pytest.raises(ValueError, match="no pile fits the ring"):
        sample_initial_state(config, np.random.default_rng(0), spec)


def _assert_clear_of_the_workspace_boundary(
    config: WorldConfig, states: list[SceneState], clearance_cm: float
) -> None:
    """Every object keeps `clearance_cm` beyond the gripper's radius from the tip's
    workspace boundary: the outer arc and the two rotation-limit rays."""
    base = np.asarray(config.base_position_cm)
    r_low, r_high = config.rotation_limits_rad
    clear = clearance_cm + config.gripper_radius_cm
    for obj in (obj for state in states for obj in state.objects):
        rel = world_vertices(obj) - base
        rho = np.hypot(rel[:, 0], rel[:, 1])
        angle = np.arctan2(-rel[:, 0], rel[:, 1])
        assert rho.max() <= config.extension_limits_cm[1] - clear
        assert np.all(rho * np.sin(angle - r_low) >= clear - 1e-9)
        assert np.all(rho * np.sin(r_high - angle) >= clear - 1e-9)


def _directions(config: WorldConfig, states: list[SceneState]) -> list[float]:
    """Each pile centre's joint-space direction from the start, degrees in [0, 360)."""
    out = []
    for state in states:
        centre = np.mean(state.centers, axis=0)
        rotation, extension = inverse_kinematics(config, (float(centre[0]), float(centre[1])))
        d_rot = (rotation - state.robot.rotation) / math.radians(config.bounds.rotation_deg)
        d_ext = (extension - state.robot.extension) / config.bounds.extension_cm
        out.append(math.degrees(math.atan2(d_ext, d_rot)) % 360.0)
    return out


@pytest.mark.parametrize(
    ("spec", "low", "high"), [(V2, 8.0, 12.5), (V5, 4.5, 7.5)], ids=["v2", "v5"]
)
def test_object_sizes(config: WorldConfig, spec: StateSetSpec, low: float, high: float) -> None:
    """The world's objects are about 10 cm across (radius 5); v5 draws radius-3 ones."""
    state = sample_initial_state(config, np.random.default_rng(0), spec)
    for obj in state.objects:
        polygon = np.asarray(obj.vertices)
        diameter = max(math.dist(a, b) for a in polygon for b in polygon)
        assert low < diameter < high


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
    assert V5.version == STATE_SET_VERSION


def test_older_sets_are_drawn_bit_for_bit_as_they_were(config: WorldConfig) -> None:
    """v1, v2 and v3 states, as the builds that sampled them drew them (SHA-256 of the
    JSON), and v4 and v5 as they are drawn since they landed."""

    def digest(states: list[SceneState]) -> str:
        return hashlib.sha256("\n".join(s.to_json() for s in states).encode()).hexdigest()

    v1 = held_out_states(config, version="singulation-states-v1")
    v2 = held_out_states(config, version="singulation-states-v2")
    assert digest(v1).startswith("89268e75c1948c2a")
    assert digest(v2).startswith("69ba09950326ee72")
    assert digest(training_states(config, 0, 5, version="singulation-states-v2")).startswith(
        "3d972e9fd08bb618"
    )
    assert digest(held_out_states(config, version=V3.version)).startswith("88064b4878e5a245")
    assert digest(held_out_states(config, version=V4.version)).startswith("d6174aad21e2e46f")
    assert digest(training_states(config, 0, 5, version=V4.version)).startswith("bb6b6a6669fe9718")
    assert digest(held_out_states(config, version=V5.version)).startswith("5b9a2b118dbc2c09")
    assert digest(training_states(config, 0, 5, version=V5.version)).startswith("c25f01ea31f322e5")


def test_unknown_state_sets_are_refused(config: WorldConfig) -> None:
    with pytest.raises(ValueError, match="unknown initial-state set"):
        held_out_states(config, version="singulation-states-v0")


def test_state_sets_are_reproducible(config: WorldConfig) -> None:
    assert training_states(config, seed=3, n=5) == training_states(config, seed=3, n=5)
    assert training_states(config, seed=3, n=5)[4] == training_states(config, seed=3, n=8)[4]
    assert [SceneState.from_json(s.to_json()) for s in held_out_states(config)] == (
        held_out_states(config)
    )


def test_negative_seeds_are_rejected(config: WorldConfig) -> None:
    with pytest.raises(ValueError, match="non-negative"):
        training_states(config, seed=-1, n=1)
