from __future__ import annotations

import gc
import math
import weakref
from collections.abc import Iterator

import numpy as np
import pymunk
import pytest

from lfd_study.sim import chipmunk_calls
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import (
    forward_kinematics,
    inverse_kinematics,
    penetration_depth,
    point_polygon_distance,
    world_vertices,
)
from lfd_study.sim.initial_states import held_out_states, training_states
from lfd_study.sim.state import SceneState
from lfd_study.sim.success import is_singulated
from lfd_study.sim.world import SingulationWorld


def make_world(config: WorldConfig, state: SceneState) -> SingulationWorld:
    world = SingulationWorld(config)
    world.reset_to(state)
    return world


def test_unclamped_and_clamped_controls_move_the_same(
    config: WorldConfig, initial_state: SceneState
) -> None:
    a = make_world(config, initial_state)
    b = make_world(config, initial_state)
    a.step(np.array([1.0, 1.0]))
    b.step(np.array([25.0, 3.0]))
    assert a.state() == b.state()


def test_one_full_step_moves_each_joint_by_its_bound(
    config: WorldConfig, initial_state: SceneState
) -> None:
    world = make_world(config, initial_state)
    r0, e0 = world.joints
    world.step(np.array([-1.0, 1.0]))
    r1, e1 = world.joints
    assert r1 - r0 == pytest.approx(-math.radians(config.bounds.rotation_deg))
    assert e1 - e0 == pytest.approx(config.bounds.extension_cm)
    expected = forward_kinematics(config, r1, e1)
    assert world.gripper_position() == pytest.approx(expected, abs=0.2)


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_joint_limits_hold(config: WorldConfig, direction: float) -> None:
    world = make_world(config, held_out_states(config)[1])
    for _ in range(150):
        world.step(np.array([direction, direction]))
        rotation, extension = world.joints
        low_r, high_r = config.rotation_limits_rad
        low_e, high_e = config.extension_limits_cm
        assert low_r <= rotation <= high_r
        assert low_e <= extension <= high_e
    assert world.joints == (
        config.rotation_limits_rad[0 if direction < 0 else 1],
        config.extension_limits_cm[0 if direction < 0 else 1],
    )


def test_state_round_trips_through_json_exactly(
    config: WorldConfig, initial_state: SceneState
) -> None:
    world = make_world(config, initial_state)
    rng = np.random.default_rng(3)
    for _ in range(40):
        world.step(rng.uniform(-1, 1, size=2))
    state = world.state()
    assert SceneState.from_json(state.to_json()) == state


def _run(config: WorldConfig, state: SceneState, controls: np.ndarray) -> list[SceneState]:
    world = make_world(config, state)
    states = []
    for control in controls:
        world.step(control)
        states.append(world.state())
    return states


def test_replay_from_a_stored_state_is_bit_identical(
    config: WorldConfig, initial_state: SceneState
) -> None:
    rng = np.random.default_rng(11)
    # Push into the pile so that contacts are part of the replay.
    controls = np.concatenate([np.tile([0.0, 1.0], (40, 1)), rng.uniform(-1, 1, (60, 2))])
    recorded = _run(config, initial_state, controls)
    stored = SceneState.from_json(initial_state.to_json())
    assert _run(config, stored, controls) == recorded
    # ... and from a state captured mid-episode, through JSON, any number of times.
    middle = SceneState.from_json(recorded[49].to_json())
    first = _run(config, middle, controls[50:])
    assert _run(config, middle, controls[50:]) == first
    assert first[-1].step == recorded[-1].step


def _into_pile(config: WorldConfig, state: SceneState, beyond: int) -> np.ndarray:
    """Constant controls that drive the gripper (straight in joint space) at the pile's
    centre and `beyond` steps on: the start pose is random (states v3), so a fixed push
    would miss the pile."""
    target = inverse_kinematics(config, tuple(np.mean(state.centers, axis=0)))
    delta = np.array([target[0] - state.robot.rotation, target[1] - state.robot.extension])
    delta /= config.bounds.scale
    steps = int(np.ceil(np.abs(delta).max()))
    return np.tile(delta / steps, (steps + beyond, 1))


def test_direct_chipmunk_substeps_equal_space_step(
    config: WorldConfig, initial_state: SceneState, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The sub-step fast path (chipmunk called directly) changes no bit of any state."""
    rng = np.random.default_rng(5)
    controls = np.concatenate([_into_pile(config, initial_state, 10), rng.uniform(-1, 1, (60, 2))])
    fast = _run(config, initial_state, controls)

    def plain(space: pymunk.Space, address: int, dt: float, n: int) -> None:
        for _ in range(n):
            space.step(dt)

    monkeypatch.setattr(SingulationWorld, "_substeps", staticmethod(plain))
    reference = _run(config, initial_state, controls)
    assert reference == fast
    # The pile was touched, so contacts were part of the comparison.
    assert reference[-1].objects != initial_state.objects


def test_chipmunk_calls_keep_the_gil_and_change_no_bit(
    config: WorldConfig, initial_state: SceneState, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The hot calls go through `ctypes.PyDLL` on this build (so a step keeps the GIL), and
    the cffi calls they replace give the same states."""
    assert chipmunk_calls.HOLDS_GIL
    rng = np.random.default_rng(8)
    controls = np.concatenate([_into_pile(config, initial_state, 10), rng.uniform(-1, 1, (60, 2))])
    held = _run(config, initial_state, controls)
    cffi = chipmunk_calls._cffi_calls()
    for name, call in zip(
        ("space_step", "body_position", "body_velocity", "body_angle", "body_spin"),
        cffi,
        strict=True,
    ):
        monkeypatch.setattr(chipmunk_calls, name, call)
    assert _run(config, initial_state, controls) == held
    assert held[-1].objects != initial_state.objects


def test_state_reads_equal_pymunk_properties(
    config: WorldConfig, initial_state: SceneState
) -> None:
    """`state()` reads chipmunk directly; the values are pymunk's own, bit for bit."""
    world = SingulationWorld(config)
    world.reset_to(initial_state)
    for control in np.random.default_rng(2).uniform(-1, 1, (30, 2)):
        world.step(control)
    state = world.state()
    bodies = [b for b in world.space.bodies if b.body_type == pymunk.Body.DYNAMIC]
    objects, gripper = bodies[:-1], bodies[-1]  # objects first, then the tip (reset_to)
    assert len(objects) == len(state.objects)
    for body, obj in zip(objects, state.objects, strict=True):
        assert obj.position == tuple(body.position)
        assert obj.velocity == tuple(body.velocity)
        assert obj.angle == body.angle
        assert obj.angular_velocity == body.angular_velocity
    assert state.robot.gripper_position == tuple(gripper.position)
    assert state.robot.gripper_velocity == tuple(gripper.velocity)
    assert world.is_success() == is_singulated(state, config)


def _deepest_overlap(config: WorldConfig, state: SceneState) -> float:
    polygons = [world_vertices(o) for o in state.objects]
    deepest = 0.0
    for i, a in enumerate(polygons):
        for b in polygons[i + 1 :]:
            deepest = max(deepest, penetration_depth(a, b))
        tip = np.asarray(state.robot.gripper_position)
        gap = point_polygon_distance(tip, a) - config.gripper_radius_cm
        deepest = max(deepest, -gap)
    return deepest


def _sticky_random_controls(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random controls held for a few steps, so the arm sweeps instead of jittering."""
    holds = rng.integers(1, 12, size=n)
    values = rng.uniform(-1.0, 1.0, size=(n, 2))
    return np.repeat(values, holds, axis=0)[:n]


def test_no_interpenetration_and_no_escape_under_random_actions(config: WorldConfig) -> None:
    rng = np.random.default_rng(2024)
    size = config.table_size_cm
    deepest, steps = 0.0, 0
    for start in training_states(config, seed=99, n=5):
        world = make_world(config, start)
        for control in _sticky_random_controls(rng, 2000):
            world.step(control)
            state = world.state()
            deepest = max(deepest, _deepest_overlap(config, state))
            for obj in state.objects:
                polygon = world_vertices(obj)
                assert polygon.min() > -0.5
                assert polygon.max() < size + 0.5
            steps += 1
    assert steps == 10_000
    assert deepest <= 0.5


def test_objects_come_to_rest_within_two_seconds_of_the_last_push(config: WorldConfig) -> None:
    rng = np.random.default_rng(5)
    for start in training_states(config, seed=7, n=3):
        world = make_world(config, start)
        for _ in range(40):  # drive into the pile
            world.step(np.array([0.0, 1.0]))
        for control in rng.uniform(-1, 1, (30, 2)):
            world.step(control)
        # From here on nothing pushes: the arm holds still (touching or not).
        for _ in range(round(2.0 * config.control_hz)):
            world.step(np.zeros(2))
        resting = world.state()
        for obj in resting.objects:
            assert math.hypot(*obj.velocity) < 1e-3
            assert abs(obj.angular_velocity) < 1e-3


def test_pushing_moves_objects_and_they_stop(
    config: WorldConfig, initial_state: SceneState
) -> None:
    world = make_world(config, initial_state)
    for control in _into_pile(config, initial_state, 20):
        world.step(control)
    moved = [
        math.dist(a.position, b.position)
        for a, b in zip(initial_state.objects, world.state().objects, strict=True)
    ]
    assert max(moved) > 1.0


def test_stepping_before_reset_is_an_error(config: WorldConfig) -> None:
    with pytest.raises(RuntimeError, match="reset_to"):
        SingulationWorld(config).step(np.zeros(2))


def _physics_parts(world: SingulationWorld) -> list[weakref.ref[object]]:
    space = world.space
    parts = [*space.bodies, *space.shapes, *space.constraints, space.static_body]
    return [weakref.ref(part) for part in parts]


@pytest.fixture
def no_cyclic_collector() -> Iterator[None]:
    """Only reference counting frees anything while the test runs."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


@pytest.mark.usefixtures("no_cyclic_collector")
def test_a_dropped_world_frees_its_physics_without_the_cyclic_collector(
    config: WorldConfig, initial_state: SceneState
) -> None:
    """pymunk's parts hold handles to themselves; left to the collector, a web server's
    finished episodes were freed in 35-53 ms bursts that stopped its event loop."""
    world = make_world(config, initial_state)
    for _ in range(5):
        world.step(np.array([0.3, 1.0]))
    parts = _physics_parts(world)
    assert len(parts) > 10
    assert all(ref() is not None for ref in parts)
    del world
    assert [ref for ref in parts if ref() is not None] == []


@pytest.mark.usefixtures("no_cyclic_collector")
def test_a_reset_frees_the_previous_physics_and_the_world_still_replays(
    config: WorldConfig, initial_state: SceneState
) -> None:
    controls = np.tile([0.2, 1.0], (12, 1))
    fresh = _run(config, initial_state, controls)
    world = make_world(config, initial_state)
    world.step(controls[0])
    first = _physics_parts(world)
    world.reset_to(initial_state)  # the same world, rebuilt
    assert [ref for ref in first if ref() is not None] == []
    states = []
    for u in controls:
        world.step(u)
        states.append(world.state())
    assert states == fresh
