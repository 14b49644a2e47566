"""Initial states of the singulation task and the fixed, versioned sets drawn from them.

What is drawn is set by a versioned `state_sets.StateSetSpec` (the paper, IV-C: the
pile's relative layout is random, the pile is rotated uniformly and translated at random;
how far and from where the robot starts is what the versions differ in, see
`state_sets`). Every function takes the version and defaults to the current one.

A pile is built by dropping objects one at a time: each new object is slid along a random
ray towards a random already placed object until it first touches the pile, so the pile
is one connected, touching cluster by construction. Piles in which some object is
already singulated are rejected.

State sets are disjoint by construction: every state has its own `SeedSequence` whose
spawn key names its set (training / held-out / benchmark), its stream and its index,
under an entropy derived from the version's name. A version's sampling never changes, so
stored studies can tell which states they saw, and redraw them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import (
    dot2,
    edge_normals,
    forward_kinematics,
    matmul2,
    point_polygon_distance,
    polygons_overlap,
    random_convex_polygon,
    world_vertices,
)
from lfd_study.sim.state import ObjectState, RobotState, SceneState
from lfd_study.sim.state_sets import STATE_SET_VERSION as STATE_SET_VERSION
from lfd_study.sim.state_sets import (
    GaussianPlacement,
    JointSpacePlacement,
    ReachPlacement,
    RingPlacement,
    StateSetSpec,
    state_set,
)
from lfd_study.sim.success import is_singulated
from lfd_study.sim.world import home_robot_state

FloatArray = npt.NDArray[np.float64]

HELD_OUT_SIZE = 30
#: The name evaluations on the held-out states are stored under (protocols, rows, exports).
HELD_OUT_SET = f"held_out_{HELD_OUT_SIZE}"
BENCHMARK_SIZE = 200

_TRAINING_KEY, _HELD_OUT_KEY, _BENCHMARK_KEY = 0, 1, 2
_MARCH_STEP_CM = 0.25
_BISECTION_STEPS = 30
_GRIPPER_CLEARANCE_CM = 2.0


def _rotated(polygon: FloatArray, angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return matmul2(polygon, np.array([[c, s], [-s, c]]))


class _Pile:
    """Polygons placed so far, with bounding circles for a cheap first test."""

    def __init__(self) -> None:
        self.polygons: list[FloatArray] = []
        #: Each placed polygon's edge normals, computed once (a slide tests it many times).
        self.normals: list[FloatArray] = []
        self.centers: list[FloatArray] = []
        self.radii: list[float] = []

    def add(self, polygon: FloatArray, center: FloatArray, radius: float) -> None:
        placed = polygon + center
        self.polygons.append(placed)
        self.normals.append(edge_normals(placed))
        self.centers.append(center)
        self.radii.append(radius)

    def overlaps(self, shape: FloatArray, center: FloatArray, radius: float) -> bool:
        for polygon, normals, other, other_radius in zip(
            self.polygons, self.normals, self.centers, self.radii, strict=True
        ):
            if float(np.hypot(*(center - other))) >= radius + other_radius:
                continue
            # Every vertex lies in its bounding circle: |coordinate| <= |centre's| + radius.
            cx, cy, ox, oy = float(center[0]), float(center[1]), float(other[0]), float(other[1])
            scale = max(abs(cx), abs(cy), abs(ox), abs(oy)) + max(radius, other_radius)
            if polygons_overlap(shape + center, polygon, normals, scale=scale):
                return True
        return False

    def first_circle_contact(
        self, anchor: FloatArray, direction: FloatArray, radius: float
    ) -> float:
        """Largest offset along the ray at which the bounding circles still meet."""
        start = 0.0
        for other, other_radius in zip(self.centers, self.radii, strict=True):
            rel = other - anchor
            along = dot2(rel, direction)  # not `@`: its last bit depends on the CPU
            across2 = dot2(rel, rel) - along * along
            reach2 = (radius + other_radius) ** 2
            if across2 < reach2:
                start = max(start, along + math.sqrt(reach2 - across2))
        return start


def _slide_into_pile(
    shape: FloatArray, anchor: FloatArray, direction: FloatArray, pile: _Pile
) -> FloatArray:
    """Where `shape`, slid from far along `direction` towards `anchor`, first touches."""
    radius = float(np.linalg.norm(shape, axis=1).max())
    free = pile.first_circle_contact(anchor, direction, radius) + 1e-6
    hit = free
    while free > 0.0:
        hit = free - _MARCH_STEP_CM
        if pile.overlaps(shape, anchor + hit * direction, radius):
            break
        free = hit
    for _ in range(_BISECTION_STEPS):
        middle = 0.5 * (free + hit)
        if pile.overlaps(shape, anchor + middle * direction, radius):
            hit = middle
        else:
            free = middle
    return np.asarray(anchor + free * direction)


def _sample_pile(
    config: WorldConfig, rng: np.random.Generator
) -> tuple[list[FloatArray], FloatArray, FloatArray]:
    """Shapes (body frame), centres and angles of a touching pile centred on the origin."""
    shapes = [random_convex_polygon(config, rng) for _ in range(config.n_objects)]
    angles = rng.uniform(0.0, 2.0 * math.pi, size=config.n_objects)
    pile = _Pile()
    first = _rotated(shapes[0], float(angles[0]))
    pile.add(first, np.zeros(2), float(np.linalg.norm(first, axis=1).max()))
    for k in range(1, config.n_objects):
        anchor = pile.centers[int(rng.integers(k))]
        heading = rng.uniform(0.0, 2.0 * math.pi)
        direction = np.array([math.cos(heading), math.sin(heading)])
        shape = _rotated(shapes[k], float(angles[k]))
        center = _slide_into_pile(shape, anchor, direction, pile)
        pile.add(shape, center, float(np.linalg.norm(shape, axis=1).max()))
    stacked = np.stack(pile.centers)
    return shapes, stacked - stacked.mean(axis=0), angles


def _gaussian_offset(placement: GaussianPlacement, rng: np.random.Generator) -> FloatArray:
    limit = placement.max_offset_sigmas * placement.spread_cm
    while True:
        offset = rng.normal(0.0, placement.spread_cm, size=2)
        if float(np.hypot(*offset)) <= limit:
            return np.asarray(offset)


def _reach_start(
    config: WorldConfig,
    placement: ReachPlacement | JointSpacePlacement,
    rng: np.random.Generator,
) -> RobotState:
    margin = math.radians(placement.start_rotation_margin_deg)
    low, high = config.rotation_limits_rad
    rotation = float(rng.uniform(low + margin, high - margin))
    extension = float(rng.uniform(*placement.start_extension_cm))
    return RobotState(rotation, extension, forward_kinematics(config, rotation, extension))


_CENTRE_TRIES = 1000


def _reach_centre(
    config: WorldConfig, placement: ReachPlacement, robot: RobotState, rng: np.random.Generator
) -> FloatArray | None:
    """A pile centre at the placement's bearing, distance and gripper separation."""
    margin = math.radians(placement.pile_bearing_margin_deg)
    low, high = config.rotation_limits_rad
    near, far = placement.separation_cm
    for _ in range(_CENTRE_TRIES):
        bearing = float(rng.uniform(low + margin, high - margin))
        distance = float(rng.uniform(*placement.pile_distance_cm))
        centre = np.array(forward_kinematics(config, bearing, distance))
        separation = float(np.hypot(*(centre - np.asarray(robot.gripper_position))))
        if near <= separation <= far:
            return centre
    return None


def _fits(config: WorldConfig, state: SceneState) -> bool:
    """On the table, gripper clear, nothing singulated yet."""
    margin = config.wall_thickness_cm
    size = config.table_size_cm
    gripper = np.asarray(state.robot.gripper_position)
    for obj in state.objects:
        polygon = world_vertices(obj)
        if polygon.min() < margin or polygon.max() > size - margin:
            return False
        clearance = point_polygon_distance(gripper, polygon) - config.gripper_radius_cm
        if clearance < _GRIPPER_CLEARANCE_CM:
            return False
    return not is_singulated(state, config)


def _boundary_clearance(config: WorldConfig, state: SceneState) -> float:
    """How far (cm) the objects stay, at the least, from the boundary of the tip's
    workspace (the two rotation-limit rays, the two extension-limit arcs), less the
    gripper's radius. A polygon's farthest point from the base and its nearest point to a
    straight ray are vertices; its nearest point to the base may lie on an edge, so that
    one is measured exactly."""
    base = np.asarray(config.base_position_cm, dtype=np.float64)
    low, high = config.rotation_limits_rad
    near, far = config.extension_limits_cm
    polygons = [world_vertices(o) for o in state.objects]
    vertices = np.concatenate(polygons) - base
    rho = np.hypot(vertices[:, 0], vertices[:, 1])
    angle = np.arctan2(-vertices[:, 0], vertices[:, 1])
    nearest = min(point_polygon_distance(base, polygon) for polygon in polygons)
    gaps = np.concatenate([far - rho, rho * np.sin(angle - low), rho * np.sin(high - angle)])
    return min(float(gaps.min()), nearest - near) - config.gripper_radius_cm


def _stratified_angle(rng: np.random.Generator, stratum: tuple[int, int] | None) -> float:
    """A direction uniform on the circle, or within the i-th N-th of it for member i of a
    fixed set of N (v4's and v5's): one uniform draw either way, so the stream is the same."""
    cell = rng.uniform()
    index, count = (0, 1) if stratum is None else stratum
    return 2.0 * math.pi * (index + cell) / count


def _placed_pile(
    config: WorldConfig,
    robot: RobotState,
    pile: tuple[list[FloatArray], FloatArray, FloatArray],
    turn: float,
    centre: FloatArray,
    clearance_cm: float,
) -> SceneState | None:
    """The pile turned by `turn` and centred on `centre`, if it fits with `clearance_cm`
    from the workspace's boundary (v4's and v5's acceptance test)."""
    shapes, centers, angles = pile
    positions = _rotated(centers, turn) + centre
    state = SceneState(step=0, robot=robot, objects=_objects(shapes, positions, angles, turn))
    if _fits(config, state) and _boundary_clearance(config, state) >= clearance_cm:
        return state
    return None


def _joint_space_state(
    config: WorldConfig,
    spec: StateSetSpec,
    placement: JointSpacePlacement,
    rng: np.random.Generator,
    stratum: tuple[int, int] | None,
) -> SceneState:
    """One v4 state: α first (never redrawn), then start, pile and offset until they fit."""
    alpha = _stratified_angle(rng, stratum)
    shapes_config = dataclasses.replace(config, object_radius_cm=placement.object_radius_cm)
    low, high = config.rotation_limits_rad
    margin = math.radians(placement.pile_rotation_margin_deg)
    step_rotation = math.radians(config.bounds.rotation_deg)
    max_turn = math.radians(spec.pile_rotation_deg)
    while True:
        robot = _reach_start(config, placement, rng)
        pile = _sample_pile(shapes_config, rng)
        turn = float(rng.uniform(-max_turn, max_turn))
        steps = float(rng.uniform(*placement.steps))
        rotation = robot.rotation + steps * math.cos(alpha) * step_rotation
        extension = robot.extension + steps * math.sin(alpha) * config.bounds.extension_cm
        if not low + margin <= rotation <= high - margin:
            continue
        if not placement.pile_extension_cm[0] <= extension <= placement.pile_extension_cm[1]:
            continue
        centre = np.asarray(forward_kinematics(config, rotation, extension))
        state = _placed_pile(config, robot, pile, turn, centre, placement.boundary_clearance_cm)
        if state is not None:
            return state


#: Draws of shapes, turn and radius before a ring direction is declared unplaceable.
_RING_TRIES = 1_000


def _ring_state(
    config: WorldConfig,
    spec: StateSetSpec,
    placement: RingPlacement,
    rng: np.random.Generator,
    stratum: tuple[int, int] | None,
) -> SceneState:
    """One v5 state: the direction first (never redrawn), then pile, turn and radius.

    Unlike v4's, this loop is bounded: a ring that cannot hold a pile in some direction is
    a wrong spec, and saying so beats sampling forever.
    """
    direction = _stratified_angle(rng, stratum)
    heading = np.array([math.cos(direction), math.sin(direction)])
    shapes_config = dataclasses.replace(config, object_radius_cm=placement.object_radius_cm)
    rotation = math.radians(placement.start_rotation_deg)
    extension = placement.start_extension_cm
    robot = RobotState(rotation, extension, forward_kinematics(config, rotation, extension))
    tip = np.asarray(robot.gripper_position, dtype=np.float64)
    max_turn = math.radians(spec.pile_rotation_deg)
    for _ in range(_RING_TRIES):
        pile = _sample_pile(shapes_config, rng)
        turn = float(rng.uniform(-max_turn, max_turn))
        centre = tip + float(rng.uniform(*placement.ring_cm)) * heading
        state = _placed_pile(config, robot, pile, turn, centre, placement.boundary_clearance_cm)
        if state is not None:
            return state
    raise ValueError(
        f"{spec.version}: no pile fits the ring at {math.degrees(direction):.1f}° "
        f"after {_RING_TRIES} draws"
    )


def _objects(
    shapes: list[FloatArray], positions: FloatArray, angles: FloatArray, turn: float
) -> tuple[ObjectState, ...]:
    return tuple(
        ObjectState(
            vertices=tuple((float(x), float(y)) for x, y in shape),
            position=(float(p[0]), float(p[1])),
            angle=float(angle + turn),
        )
        for shape, p, angle in zip(shapes, positions, angles, strict=True)
    )


def sample_initial_state(
    config: WorldConfig,
    rng: np.random.Generator,
    spec: StateSetSpec | None = None,
    *,
    stratum: tuple[int, int] | None = None,
) -> SceneState:
    """Draw one initial state of `spec` (default: the current set).

    `stratum` = (i, N): member i of a fixed set of N, for placements that spread a fixed
    set evenly over a drawn quantity (v4's and v5's direction); the others ignore it.
    """
    spec = state_set() if spec is None else spec
    placement = spec.placement
    if isinstance(placement, JointSpacePlacement):
        return _joint_space_state(config, spec, placement, rng, stratum)
    if isinstance(placement, RingPlacement):
        return _ring_state(config, spec, placement, rng, stratum)
    max_rotation = math.radians(spec.pile_rotation_deg)
    while True:
        if isinstance(placement, ReachPlacement):
            robot = _reach_start(config, placement, rng)
        else:
            robot = home_robot_state(config)
        shapes, centers, angles = _sample_pile(config, rng)
        turn = float(rng.uniform(-max_rotation, max_rotation))
        positions = _rotated(centers, turn)
        if isinstance(placement, ReachPlacement):
            centre = _reach_centre(config, placement, robot, rng)
            if centre is None:
                continue
            positions = positions + centre
        else:
            # Added in this order, as v1/v2 always were: their states stay bit for bit.
            offset = _gaussian_offset(placement, rng)
            positions = positions + np.asarray(placement.centre_cm) + offset
        state = SceneState(step=0, robot=robot, objects=_objects(shapes, positions, angles, turn))
        if _fits(config, state):
            return state


def _version_entropy(version: str) -> int:
    return int.from_bytes(hashlib.sha256(version.encode()).digest()[:16], "little")


def state_rng(*spawn_key: int, version: str = STATE_SET_VERSION) -> np.random.Generator:
    """The generator of one member of a state set, named by its spawn key."""
    sequence = np.random.SeedSequence(entropy=_version_entropy(version), spawn_key=spawn_key)
    return np.random.Generator(np.random.PCG64(sequence))


def training_state(
    config: WorldConfig, seed: int, index: int, *, version: str = STATE_SET_VERSION
) -> SceneState:
    """Member `index` of training stream `seed` (any member can be drawn on its own)."""
    if seed < 0 or index < 0:
        raise ValueError("seed and index must be non-negative")
    rng = state_rng(_TRAINING_KEY, seed, index, version=version)
    return sample_initial_state(config, rng, state_set(version))


def training_states(
    config: WorldConfig, seed: int, n: int, *, version: str = STATE_SET_VERSION
) -> list[SceneState]:
    """The first `n` states of training stream `seed`."""
    return [training_state(config, seed, i, version=version) for i in range(n)]


@lru_cache(maxsize=8)
def _fixed_set(config: WorldConfig, key: int, size: int, version: str) -> tuple[SceneState, ...]:
    spec = state_set(version)
    return tuple(
        sample_initial_state(config, state_rng(key, i, version=version), spec, stratum=(i, size))
        for i in range(size)
    )


def held_out_states(config: WorldConfig, *, version: str = STATE_SET_VERSION) -> list[SceneState]:
    """The 30 held-out test states (the paper's evaluation set)."""
    return list(_fixed_set(config, _HELD_OUT_KEY, HELD_OUT_SIZE, version))


def benchmark_states(config: WorldConfig, *, version: str = STATE_SET_VERSION) -> list[SceneState]:
    """The 200 states on which the scripted supervisor is benchmarked."""
    return list(_fixed_set(config, _BENCHMARK_KEY, BENCHMARK_SIZE, version))
