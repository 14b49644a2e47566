"""The realised spread of a set of initial states, next to the parameters that drew it.

Truncation and rejection make a sampler's realised spread differ from its stated
parameters (v2 states σ = 20 cm; the truncated, rejected offsets have SD ≈ 15 × 12 cm),
so what a state set *is* is reported from its states, not quoted from its spec:

- the pile's centroid: mean and SD in x and y;
- its bearing and distance from the robot's base;
- the gripper's start pose (rotation, extension);
- the nearest object: its distance from the gripper, and the fewest control steps that
  bring the gripper to its centre (each joint moves at most its bound per step, so it is
  max(|Δrotation| / bound, |Δextension| / bound)), which must leave time within the
  horizon to push;
- the pile's offset from the start in joint space, in control steps (rotation steps,
  extension steps): its direction α and length. A constant control moves the joints
  along one ray of that plane, so how evenly α covers the circle (the largest gap between
  neighbouring directions) bounds how many piles one constant can meet (v4 spreads it);
- the same offset in the table's plane, from the gripper: its length in cm and heading
  (v5 places the pile on a ring around the gripper, its heading spread over the circle);
- the objects' size (mean distance of a vertex from the object's centre).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import inverse_kinematics, point_polygon_distance, world_vertices
from lfd_study.sim.state import SceneState
from lfd_study.sim.state_sets import GaussianPlacement, StateSetSpec

FloatArray = npt.NDArray[np.float64]


def _summary(values: FloatArray) -> dict[str, float]:
    return {
        "min": float(values.min()),
        "median": float(np.median(values)),
        "max": float(values.max()),
        "mean": float(values.mean()),
        "sd": float(values.std()),
    }


def truncated_gaussian_sd(spread: float, max_sigmas: float) -> float:
    """Per-axis SD of an isotropic Gaussian (σ = `spread`) truncated at radius c·σ.

    σ·sqrt(1 − a·e^−a / (1 − e^−a)) with a = c²/2 (0.68 σ at c = 1.5): what the spec
    promises before rejection (a pile that does not fit the table is redrawn).
    """
    a = max_sigmas**2 / 2.0
    return spread * math.sqrt(1.0 - a * math.exp(-a) / (1.0 - math.exp(-a)))


def steps_to_reach(config: WorldConfig, state: SceneState, point: tuple[float, float]) -> int:
    """The fewest control steps that can bring the gripper to `point` (joint limits apart)."""
    rotation, extension = inverse_kinematics(config, point)
    rotation = min(max(rotation, config.rotation_limits_rad[0]), config.rotation_limits_rad[1])
    extension = min(max(extension, config.extension_limits_cm[0]), config.extension_limits_cm[1])
    d_rot = abs(rotation - state.robot.rotation) / math.radians(config.bounds.rotation_deg)
    d_ext = abs(extension - state.robot.extension) / config.bounds.extension_cm
    return math.ceil(max(d_rot, d_ext))


def realised_spread(
    config: WorldConfig, states: Sequence[SceneState], spec: StateSetSpec
) -> dict[str, Any]:
    """The spread of `states` (drawn from `spec`), next to `spec`'s parameters."""
    centroids = np.array([np.mean(s.centers, axis=0) for s in states])
    base = np.asarray(config.base_position_cm)
    rel = centroids - base
    bearing = np.degrees(np.arctan2(-rel[:, 0], rel[:, 1]))
    distance = np.hypot(rel[:, 0], rel[:, 1])
    nearest_cm, nearest_steps = [], []
    for state in states:
        gripper = np.asarray(state.robot.gripper_position)
        gaps = [point_polygon_distance(gripper, world_vertices(o)) for o in state.objects]
        k = int(np.argmin(gaps))
        nearest_cm.append(gaps[k] - config.gripper_radius_cm)
        nearest_steps.append(steps_to_reach(config, state, state.objects[k].position))
    direction, offset_steps = _joint_offsets(config, states, centroids)
    tips = np.array([s.robot.gripper_position for s in states], dtype=np.float64)
    offset_cm = centroids - tips
    heading = np.degrees(np.arctan2(offset_cm[:, 1], offset_cm[:, 0])) % 360.0
    radii = np.array(
        [np.mean(np.hypot(*np.asarray(o.vertices).T)) for s in states for o in s.objects]
    )
    configured: dict[str, Any] = spec.to_dict()
    placement = spec.placement
    if isinstance(placement, GaussianPlacement):
        configured["expected_sd_cm"] = truncated_gaussian_sd(
            placement.spread_cm, placement.max_offset_sigmas
        )
    return {
        "state_set_version": spec.version,
        "states": len(states),
        "configured": configured,
        "horizon": config.horizon,
        "pile_centre_cm": {
            "mean_x": float(centroids[:, 0].mean()),
            "mean_y": float(centroids[:, 1].mean()),
            "sd_x": float(centroids[:, 0].std()),
            "sd_y": float(centroids[:, 1].std()),
        },
        "pile_bearing_deg": _summary(bearing),
        "pile_distance_cm": _summary(distance),
        "start_rotation_deg": _summary(np.degrees([s.robot.rotation for s in states])),
        "start_extension_cm": _summary(np.array([s.robot.extension for s in states])),
        "nearest_object_cm": _summary(np.array(nearest_cm)),
        "steps_to_nearest_object": _summary(np.array(nearest_steps, dtype=np.float64)),
        "pile_direction_deg": _summary(direction),
        "largest_direction_gap_deg": _largest_gap(direction),
        "pile_offset_steps": _summary(offset_steps),
        "pile_offset_cm": _summary(np.hypot(offset_cm[:, 0], offset_cm[:, 1])),
        "pile_heading_deg": _summary(heading),
        "largest_heading_gap_deg": _largest_gap(heading),
        "object_radius_cm": _summary(radii),
    }


def _joint_offsets(
    config: WorldConfig, states: Sequence[SceneState], centroids: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Direction (degrees in [0, 360)) and length of each pile centre's offset from the
    start in the plane of (rotation steps, extension steps)."""
    step_rotation = math.radians(config.bounds.rotation_deg)
    offsets = []
    for state, centre in zip(states, centroids, strict=True):
        rotation, extension = inverse_kinematics(config, (float(centre[0]), float(centre[1])))
        offsets.append(
            (
                (rotation - state.robot.rotation) / step_rotation,
                (extension - state.robot.extension) / config.bounds.extension_cm,
            )
        )
    d = np.array(offsets)
    return np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360.0, np.hypot(d[:, 0], d[:, 1])


def _largest_gap(directions: FloatArray) -> float:
    """The widest arc of the circle that holds no direction, in degrees."""
    ordered = np.sort(directions)
    gaps = np.diff(np.concatenate([ordered, ordered[:1] + 360.0]))
    return float(gaps.max())
