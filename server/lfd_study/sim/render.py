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

import cv2
import numpy as np
import numpy.typing as npt

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import world_vertices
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
    res = config.policy_resolution if resolution is None else resolution
    scale = res / config.table_size_cm
    image = np.zeros((res, res), dtype=np.uint8)
    polygons = [_to_pixels(world_vertices(obj), scale, res) for obj in state.objects]
    cv2.fillPoly(image, polygons, 255, lineType=cv2.LINE_8, shift=_SHIFT)
    gx, gy = state.robot.gripper_position
    radius = max(config.gripper_radius_cm * scale, _MIN_GRIPPER_PIXELS)
    center = (round(gx * scale * _ONE), round((res - gy * scale) * _ONE))
    cv2.circle(image, center, round(radius * _ONE), 255, -1, cv2.LINE_8, _SHIFT)
    return image


def render_color(
    state: SceneState, config: WorldConfig, size: int = 512, show_success: bool = True
) -> UInt8Array:
    """An RGB picture of the scene for people: (size, size, 3) uint8."""
    scale = size / config.table_size_cm
    image = np.empty((size, size, 3), dtype=np.uint8)
    image[:] = TABLE_RGB
    aa = cv2.LINE_AA
    polygons = [_to_pixels(world_vertices(obj), scale, size) for obj in state.objects]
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
