"""Pure renderers of a `SceneState`.

`render_policy_view` is the robot's overhead camera after segmentation: a binary uint8
image, 255 where an object or the gripper tip is, 0 elsewhere (the range Gymnasium expects
of images; divide by 255 for {0, 1}). Row 0 is the far edge of the table, so the robot's
base is at the bottom, as in the paper's overhead camera. It sits in the control loop, so
it draws with a few `cv2.fillPoly` calls on a fresh array and keeps no state.

`render_color` is for people: red objects on a light table, the arm as a grey link from
its base to the tip, and optional green rings around singulated objects.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import stacked_world_vertices
from lfd_study.sim.state import SceneState
from lfd_study.sim.success import singulated_objects

UInt8Array = npt.NDArray[np.uint8]

_SHIFT = 4  # sub-pixel bits for cv2 drawing
_ONE = 1 << _SHIFT
_MIN_GRIPPER_PIXELS = 1.5

TABLE_RGB = (236, 232, 222)
OBJECT_RGB = (200, 30, 30)
OBJECT_EDGE_RGB = (120, 10, 10)
ARM_RGB = (110, 110, 120)
GRIPPER_RGB = (40, 40, 50)
SUCCESS_RGB = (30, 170, 60)


def _polygon_pixels(state: SceneState, scale: float, size: int) -> list[npt.NDArray[np.int32]]:
    """Every object's polygon in fixed-point pixels, converted in one pass."""
    points, ends = stacked_world_vertices(state.objects)
    return np.split(_to_pixels(points, scale, size), ends[:-1])


def _to_pixels(points: npt.NDArray[np.float64], scale: float, size: int) -> npt.NDArray[np.int32]:
    """Table cm -> fixed-point pixel coordinates (x right, y down from the far edge)."""
    pixels = np.empty_like(points)
    pixels[..., 0] = points[..., 0] * scale
    pixels[..., 1] = size - points[..., 1] * scale
    return np.asarray(np.rint(pixels * _ONE), dtype=np.int32)


def render_policy_view(
    state: SceneState, config: WorldConfig, resolution: int | None = None
) -> UInt8Array:
    """The binary overhead image the policy sees: (res, res) uint8 in {0, 255}."""
    image: UInt8Array = render_policy_views([state], config, resolution)[0]
    return image


def render_policy_views(
    states: Sequence[SceneState],
    config: WorldConfig,
    resolution: int | None = None,
    value: int = 255,
) -> UInt8Array:
    """`render_policy_view` of many states at once: (B, res, res) uint8 in {0, `value`}.

    Batched rollouts render every world each step, so the geometry of all their objects is
    transformed to pixels in one vectorised pass; only the rasterisation is per image.
    `value=1` gives the {0, 1} arrays the learner stores, without a thresholding pass.
    """
    res = config.policy_resolution if resolution is None else resolution
    scale = res / config.table_size_cm
    images = np.zeros((len(states), res, res), dtype=np.uint8)
    if not states:
        return images
    objects = [obj for state in states for obj in state.objects]
    points, ends = stacked_world_vertices(objects)
    polygons = np.split(_to_pixels(points, scale, res), ends[:-1])
    tips = np.array([state.robot.gripper_position for state in states], dtype=np.float64)
    tip_pixels = [(int(x), int(y)) for x, y in _to_pixels(tips, scale, res)]
    radius = round(max(config.gripper_radius_cm * scale, _MIN_GRIPPER_PIXELS) * _ONE)
    first = 0
    for image, state, tip in zip(images, states, tip_pixels, strict=True):
        last = first + len(state.objects)
        cv2.fillPoly(image, polygons[first:last], value, lineType=cv2.LINE_8, shift=_SHIFT)
        cv2.circle(image, tip, radius, value, -1, cv2.LINE_8, _SHIFT)
        first = last
    return images


def render_color(
    state: SceneState, config: WorldConfig, size: int = 512, show_success: bool = True
) -> UInt8Array:
    """An RGB picture of the scene for people: (size, size, 3) uint8."""
    scale = size / config.table_size_cm
    image = np.empty((size, size, 3), dtype=np.uint8)
    image[:] = TABLE_RGB
    aa = cv2.LINE_AA
    polygons = _polygon_pixels(state, scale, size)
    cv2.fillPoly(image, polygons, OBJECT_RGB, lineType=aa, shift=_SHIFT)
    cv2.polylines(image, polygons, True, OBJECT_EDGE_RGB, max(1, size // 256), aa, _SHIFT)

    if show_success:
        for index in singulated_objects(state, config):
            obj = state.objects[index]
            radius = max(math.hypot(vx, vy) for vx, vy in obj.vertices) + 1.5
            ring = round(radius * scale * _ONE)
            x, y = obj.position
            center = (round(x * scale * _ONE), round((size - y * scale) * _ONE))
            cv2.circle(image, center, ring, SUCCESS_RGB, max(2, size // 170), aa, _SHIFT)

    base = np.asarray(config.base_position_cm, dtype=np.float64)
    tip = np.asarray(state.robot.gripper_position, dtype=np.float64)
    base_px, tip_px = _to_pixels(np.stack([base, tip]), scale, size)
    link = max(2, round(2.0 * scale))
    cv2.line(image, tuple(base_px), tuple(tip_px), ARM_RGB, link, aa, _SHIFT)
    cv2.circle(image, tuple(base_px), round(3.0 * scale * _ONE), ARM_RGB, -1, aa, _SHIFT)
    gripper = round(max(config.gripper_radius_cm * scale, 2.0) * _ONE)
    cv2.circle(image, tuple(tip_px), gripper, GRIPPER_RGB, -1, aa, _SHIFT)
    return image
