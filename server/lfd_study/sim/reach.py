"""Whether a pile can be reached within an episode's horizon.

A participant (or a policy) can only singulate a pile the gripper can touch before the
episode ends. The arm moves each joint by at most its bound per step, both at once, so the
tip positions reachable in `H` steps are exactly the joint-space box
`|Δrotation| ≤ H·dθ, |Δextension| ≤ H·dℓ` cut by the joint limits: an annular sector
about the arm's base. A pile is reachable when some object comes within the gripper's
radius of that sector.

The distance of a point to the sector is exact (radial inside its angles, to the nearer
bounding ray segment outside them); the objects' outlines are sampled every `SAMPLE_CM`,
so a gap is found to within half of that. The pilot's practice pile at 68.8 cm with 65 cm
of reach in 40 steps is outside by 2 cm.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import _point_segment_distances, fma_array, world_polygons
from lfd_study.sim.state import SceneState

FloatArray = npt.NDArray[np.float64]

#: The spacing of the sampled object outlines, in cm.
SAMPLE_CM = 0.25


def reachable_region(
    config: WorldConfig, state: SceneState, steps: int
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The joint ranges (rotation in rad, extension in cm) reachable in `steps` steps."""
    bounds = config.bounds.scale
    d_rot, d_ext = float(bounds[0]) * steps, float(bounds[1]) * steps
    lo_r, hi_r = config.rotation_limits_rad
    lo_e, hi_e = config.extension_limits_cm
    r0, e0 = state.robot.rotation, state.robot.extension
    return (
        (max(lo_r, r0 - d_rot), min(hi_r, r0 + d_rot)),
        (max(lo_e, e0 - d_ext), min(hi_e, e0 + d_ext)),
    )


def _outline(polygon: FloatArray) -> FloatArray:
    """Points along a polygon's edges, at most `SAMPLE_CM` apart."""
    ends = np.roll(polygon, -1, axis=0)
    d = ends - polygon
    # Each edge's length as `np.linalg.norm` took it where the sets were drawn (a fused
    # dot product: see `geometry.dot2`), so the sample counts are the same on every machine.
    lengths = np.sqrt(fma_array(d[:, 1], d[:, 1], d[:, 0] * d[:, 0]))
    pts = []
    for a, b, length in zip(polygon, ends, lengths.tolist(), strict=True):
        n = max(1, math.ceil(length / SAMPLE_CM))
        pts.append(a + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (b - a))
    return np.concatenate(pts)


def pile_gap_cm(config: WorldConfig, state: SceneState, steps: int) -> float:
    """How far (cm) the nearest object stays from the gripper's edge at best within
    `steps` steps; 0 when some object can be touched."""
    (r_lo, r_hi), (e_lo, e_hi) = reachable_region(config, state, steps)
    base = np.asarray(config.base_position_cm, dtype=np.float64)
    points = np.concatenate([_outline(p) for p in world_polygons(state.objects)]) - base
    rho = np.hypot(points[:, 0], points[:, 1])
    # The arm's rotation that points at each sample (rotation 0 along +y, counter-clockwise).
    angle = np.arctan2(-points[:, 0], points[:, 1])
    inside = (angle >= r_lo) & (angle <= r_hi)
    radial = np.maximum(np.maximum(e_lo - rho, rho - e_hi), 0.0)
    rays = []
    for r in (r_lo, r_hi):
        direction = np.array([-math.sin(r), math.cos(r)])
        start, end = (e_lo * direction)[None], (e_hi * direction)[None]
        rays.append(_point_segment_distances(points, start, end)[:, 0])
    outside = np.minimum(rays[0], rays[1])
    gap = float(np.where(inside, radial, outside).min())
    return max(0.0, gap - config.gripper_radius_cm)


def is_reachable(config: WorldConfig, state: SceneState, steps: int) -> bool:
    """Whether some object of the pile can be touched within `steps` steps."""
    return pile_gap_cm(config, state, steps) == 0.0
