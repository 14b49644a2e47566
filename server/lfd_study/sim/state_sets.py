"""The versioned initial-state distributions of the singulation task.

A study records the version it draws from (`studies.state_set_version`), so every version
a study may have been stored under stays defined here, sampled exactly as it was: its
parameters are frozen in its `StateSetSpec` and its random streams are keyed by its name.
Changing how states are drawn means adding a version, never editing one.

- v1: the pile's translation ~ isotropic Gaussian, σ = √20 cm (the first landing read the
  paper's "variance of 20 cm" as 20 cm²), truncated at 3σ; robot at home. Every pile sat
  straight ahead and a constant forward push singulated about 0.9 of them.
- v2 (the default until v5): σ = 20 cm (20 cm read as a length), truncated at 1.5σ;
  robot at home. The best of ten constant pushes singulated 0.33 of the held-out states,
  the supervisor's mean control 0.50: a blind policy still did half the task.
- v3 (defined, never the default): the robot starts anywhere in its workspace and the
  pile lies 40–60 cm from its gripper, anywhere the arm can reach (`ReachPlacement`). A
  push that touches a pile singulates an object 0.7–1.0 of the time (measured), so what a
  constant control can do is bounded by how many piles its one path touches; from a
  random start to a far pile that is about a fifth (`lfd-study sim --baselines`,
  DEVELOPERS.md).
- v4: the pile is placed in the robot's joint space, relative to a random start: its
  centre lies a random number of control steps away in a direction of the (rotation,
  extension) plane drawn uniformly over the circle, every object keeps clear of the
  workspace's boundary, and the objects are smaller relative to the reach (radius 3.5
  against the world's 5 cm: the task change). A constant control moves the joints along
  one ray of that plane (until a limit stops it), so it meets only the piles whose
  direction lies near its own; the fixed sets (held-out, benchmark) spread the
  directions evenly (one per 1/N of the circle, jittered), the training streams draw
  them independently from the same uniform law. Objects of radius 5 still let the best
  of 121 constants singulate 5–7 of 30 piles: the pile covers ±15–20° of directions.
- v5 (current): v4's discrimination from one fixed start (`RingPlacement`). v4's varying
  start is what 60 demonstrations could not cover (an exact-state MLP singulated 0.80 of
  the starts it was shown and 0.13 of new ones), so v5 keeps the robot at one pose in the middle of
  its joint space and puts the pile on a ring around the gripper, in a direction drawn
  uniformly over the circle (spread evenly over the fixed sets, as v4's). The ring's
  radius is what the workspace allows around that pose (the rotation limits, ~22 cm to
  the side), so the objects are smaller again (radius 3 cm) to keep a constant control's
  one path to about an eighth of the piles.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

#: The paper samples the cluster translation from "an isotropic Gaussian with variance of
#: 20 cm"; v2 reads 20 cm as the per-axis standard deviation.
PAPER_CLUSTER_SPREAD_CM = 20.0
PAPER_CLUSTER_ROTATION_DEG = 15.0


@dataclass(frozen=True)
class GaussianPlacement:
    """The robot at home; the pile's centre at `centre_cm` + an isotropic Gaussian offset.

    Offsets beyond `max_offset_sigmas`·σ are redrawn (the pile stays on the table).
    """

    centre_cm: tuple[float, float]
    spread_cm: float
    max_offset_sigmas: float


@dataclass(frozen=True)
class ReachPlacement:
    """The robot starts at a random pose; the pile is far from its gripper, any direction.

    Start: rotation uniform within the joint limits less `start_rotation_margin_deg`,
    extension uniform in `start_extension_cm`. Pile centre: bearing (from the robot's
    base) uniform within the limits less `pile_bearing_margin_deg`, distance from the base
    uniform in `pile_distance_cm`, kept when its distance from the gripper lies in
    `separation_cm`. The margins keep the pile off the joint limits, so a control that
    saturates a joint and slides along its limit does not sweep piles for free.
    """

    start_rotation_margin_deg: float
    start_extension_cm: tuple[float, float]
    pile_bearing_margin_deg: float
    pile_distance_cm: tuple[float, float]
    separation_cm: tuple[float, float]


@dataclass(frozen=True)
class JointSpacePlacement:
    """The pile at a random joint-space offset from a random start (v4).

    Start: as `ReachPlacement`'s. Direction α of the offset in the plane of (rotation
    steps, extension steps): uniform on the circle, drawn once per state before any
    rejection (so its law stays uniform; a fixed set of N states takes α_i in the i-th
    N-th of the circle). Offset length: uniform in `steps` control steps (Euclidean in
    that plane: a diagonal needs the fewest, max(|Δθ|, |Δℓ|) steps). The pile's centre
    must lie within the rotation limits less `pile_rotation_margin_deg` and at an
    extension in `pile_extension_cm`; every object keeps `boundary_clearance_cm` (beyond
    the gripper's radius) from the boundary of the tip's workspace, so a control that
    drives a joint into its limit and slides along it meets nothing. Objects are drawn
    with radius `object_radius_cm` instead of the world's.
    """

    start_rotation_margin_deg: float
    start_extension_cm: tuple[float, float]
    pile_rotation_margin_deg: float
    pile_extension_cm: tuple[float, float]
    steps: tuple[float, float]
    boundary_clearance_cm: float
    object_radius_cm: float


@dataclass(frozen=True)
class RingPlacement:
    """One fixed start; the pile on a ring around the gripper, any direction (v5).

    Start: rotation `start_rotation_deg`, extension `start_extension_cm`, every state.
    Direction of the pile's centre from the gripper, in the table's plane: uniform on the
    circle, drawn once per state before any rejection (a fixed set of N states takes the
    i-th N-th of the circle, jittered, as v4's). Distance: uniform in `ring_cm`. Pile
    shapes, turn and distance are redrawn until every object keeps
    `boundary_clearance_cm` (beyond the gripper's radius) from the boundary of the tip's
    workspace; objects have radius `object_radius_cm` instead of the world's.
    """

    start_rotation_deg: float
    start_extension_cm: float
    ring_cm: tuple[float, float]
    boundary_clearance_cm: float
    object_radius_cm: float


Placement = GaussianPlacement | ReachPlacement | JointSpacePlacement | RingPlacement


@dataclass(frozen=True)
class StateSetSpec:
    """One versioned initial-state distribution (the pile turns in ±`pile_rotation_deg`)."""

    version: str
    placement: Placement
    pile_rotation_deg: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready parameters, with the placement's kind."""
        data = asdict(self)
        data["placement"]["kind"] = type(self.placement).__name__
        return data


V1 = StateSetSpec(
    "singulation-states-v1",
    GaussianPlacement((60.0, 55.0), math.sqrt(20.0), 3.0),
    PAPER_CLUSTER_ROTATION_DEG,
)
V2 = StateSetSpec(
    "singulation-states-v2",
    GaussianPlacement((60.0, 55.0), PAPER_CLUSTER_SPREAD_CM, 1.5),
    PAPER_CLUSTER_ROTATION_DEG,
)
V3 = StateSetSpec(
    "singulation-states-v3",
    ReachPlacement(
        start_rotation_margin_deg=3.0,
        start_extension_cm=(20.0, 85.0),
        pile_bearing_margin_deg=5.0,
        pile_distance_cm=(30.0, 80.0),
        separation_cm=(40.0, 60.0),
    ),
    pile_rotation_deg=180.0,
)

V4 = StateSetSpec(
    "singulation-states-v4",
    JointSpacePlacement(
        start_rotation_margin_deg=3.0,
        start_extension_cm=(20.0, 85.0),
        pile_rotation_margin_deg=3.0,
        pile_extension_cm=(25.0, 82.0),
        steps=(25.0, 45.0),
        boundary_clearance_cm=3.0,
        object_radius_cm=3.5,
    ),
    pile_rotation_deg=180.0,
)

V5 = StateSetSpec(
    "singulation-states-v5",
    RingPlacement(
        start_rotation_deg=0.0,
        start_extension_cm=52.5,
        ring_cm=(21.0, 23.0),
        boundary_clearance_cm=2.0,
        object_radius_cm=3.0,
    ),
    pile_rotation_deg=180.0,
)

STATE_SETS: dict[str, StateSetSpec] = {spec.version: spec for spec in (V1, V2, V3, V4, V5)}
#: The set new studies draw from: v5. On its held-out 30 the supervisor singulates 1.00,
#: the best of 121 constant controls 0.10 and a random policy 0.00 (issue 11's bars), and
#: the `fast` CNN on 60 noiseless planning-supervisor demonstrations 0.44 (three streams;
#: docs/ablation.md, "... states v5"). v4 holds the bars too but its varying start is not
#: learnable from 60 demonstrations (0.10); v2, the default before, let a constant
#: control singulate half its piles. Studies keep the version they began with.
STATE_SET_VERSION = V5.version


def state_set(version: str | None = None) -> StateSetSpec:
    """The spec of `version` (default: the current set); unknown versions are an error."""
    name = STATE_SET_VERSION if version is None else version
    try:
        return STATE_SETS[name]
    except KeyError:
        known = ", ".join(sorted(STATE_SETS))
        raise ValueError(f"unknown initial-state set {name!r} (known: {known})") from None
