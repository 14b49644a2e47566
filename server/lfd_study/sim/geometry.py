"""Plane geometry shared by the world, the initial-state sampler, renderers and tests.

Polygons are (n, 2) float arrays, counter-clockwise. Kept free of pymunk so that checks
(overlap, penetration, distance) can judge the physics from outside.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from fractions import Fraction
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import ObjectState, Vec2

FloatArray = npt.NDArray[np.float64]


def forward_kinematics(config: WorldConfig, rotation: float, extension: float) -> Vec2:
    """Gripper tip position for joint values (rotation 0 points along +y)."""
    bx, by = config.base_position_cm
    return (bx - extension * math.sin(rotation), by + extension * math.cos(rotation))


def inverse_kinematics(config: WorldConfig, point: Vec2) -> tuple[float, float]:
    """Joint values (rotation, extension) that put the tip at `point` (no limits applied)."""
    dx = point[0] - config.base_position_cm[0]
    dy = point[1] - config.base_position_cm[1]
    return (math.atan2(-dx, dy), math.hypot(dx, dy))


@lru_cache(maxsize=4096)
def _local_vertices(vertices: tuple[Vec2, ...]) -> FloatArray:
    """An object's body-frame polygon as a read-only array (shared by every state of it)."""
    array = np.array(vertices, dtype=np.float64)
    array.flags.writeable = False
    return array


def stacked_world_vertices(objects: Sequence[ObjectState]) -> tuple[FloatArray, list[int]]:
    """All objects' polygons in table coordinates, stacked (N, 2), and where each ends.

    One vectorised transform for the whole scene instead of one small matrix product per
    object: renderers call this in the control loop, where the per-call overhead of
    numpy on 4–7 points was most of the cost.
    """
    local = [_local_vertices(obj.vertices) for obj in objects]
    counts = [len(v) for v in local]
    points = np.concatenate(local)
    angles = np.repeat(np.array([obj.angle for obj in objects]), counts)
    offsets = np.repeat(np.array([obj.position for obj in objects], dtype=np.float64), counts, 0)
    c, s = np.cos(angles), np.sin(angles)
    x, y = points[:, 0], points[:, 1]
    out = np.empty_like(points)
    out[:, 0] = x * c - y * s + offsets[:, 0]
    out[:, 1] = x * s + y * c + offsets[:, 1]
    return out, list(itertools.accumulate(counts))


def fma(a: float, b: float, c: float) -> float:
    """``a * b + c`` rounded once, as a fused multiply-add instruction computes it.

    Exact through fractions for finite inputs (Python 3.13 has `math.fma`); for the few
    scalar products of the initial-state sampler, not for its arrays.
    """
    return float(Fraction(a) * Fraction(b) + Fraction(c))


_VELTKAMP = 134217729.0  # 2**27 + 1: splits a double into two 26-bit halves


def _two_product(a: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(p, e) with p = fl(a * b) and p + e = a * b exactly (Dekker, Veltkamp's split)."""
    p = a * b
    t = _VELTKAMP * a
    a_hi = t - (t - a)
    a_lo = a - a_hi
    t = _VELTKAMP * b
    b_hi = t - (t - b)
    b_lo = b - b_hi
    return p, ((a_hi * b_hi - p) + a_hi * b_lo + a_lo * b_hi) + a_lo * b_lo


def _two_sum(a: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(s, e) with s = fl(a + b) and s + e = a + b exactly (Knuth)."""
    s = a + b
    b_virtual = s - a
    return s, (a - (s - b_virtual)) + (b - b_virtual)


def _add_round_to_odd(a: FloatArray, b: FloatArray) -> FloatArray:
    """a + b rounded to odd: truncated, with the last bit set when anything was lost."""
    s, e = _two_sum(a, b)
    even_and_inexact = (e != 0.0) & ((s.view(np.int64) & 1) == 0)
    toward = np.where(e > 0.0, np.inf, -np.inf)
    return np.where(even_and_inexact, np.nextafter(s, toward), s)


def fma_array(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """Elementwise ``a * b + c`` rounded once (broadcasting), without an FMA instruction.

    numpy has no fused multiply-add, and `fma` (fractions) is too slow for the sampler's
    arrays. This is Boldo and Melquiond's emulation (IEEE Trans. Computers 57(4), 2008):
    the exact product and sum as pairs of doubles, their low parts added with rounding to
    odd, then one rounding to nearest, which they prove correctly rounded. It holds for
    finite inputs whose products neither overflow nor underflow (the sampler's centimetres
    and unit vectors); `tests/sim/test_fused_arithmetic.py` checks it against `fma` bit
    for bit, ties and cancellations included.
    """
    a, b, c = np.asarray(a, np.float64), np.asarray(b, np.float64), np.asarray(c, np.float64)
    product_hi, product_lo = _two_product(a, b)
    sum_hi, sum_lo = _two_sum(c, product_hi)
    return np.asarray(sum_hi + _add_round_to_odd(sum_lo, product_lo))


def matmul2(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a @ b`` for (n, 2) by (2, m) arrays, each entry ``fma(a1, b1, a0 * b0)``.

    The state sets were drawn with `@`, which numpy hands to OpenBLAS's dgemm: its AVX2
    and AVX-512 kernels compute each entry so, a kernel without FMA (OpenBLAS's
    Sandybridge, or another BLAS) rounds twice and draws other piles. Written out, the
    recorded arithmetic is the same on every machine (see `dot2`).
    """
    return fma_array(a[:, 1:2], b[1:2, :], a[:, 0:1] * b[0:1, :])


def dot2(u: FloatArray, v: FloatArray) -> float:
    """The dot product of two 2-vectors as ``fma(u1, v1, u0 * v0)``, on every machine.

    The state sets were drawn with ``u @ v``, which numpy hands to OpenBLAS's ``ddot``,
    and that kernel depends on the CPU: the AVX-512 one (under which the recorded v1–v5
    digests hold) fuses the second product into the first, the AVX2 one (chosen on an AMD
    EPYC with AVX-512, 2026-12-25) does not. The last bit differs for about one product in four,
    the sampler's bisection then takes another branch now and then, and v2–v5 came out
    as other piles (`test_older_sets_are_drawn_bit_for_bit_as_they_were` failed there).
    Written out, the recorded arithmetic is the same everywhere.
    """
    return fma(float(u[1]), float(v[1]), float(u[0]) * float(v[0]))


def world_polygons(objects: Sequence[ObjectState]) -> list[FloatArray]:
    """Every object's polygon in table coordinates (`stacked_world_vertices`, split)."""
    points, ends = stacked_world_vertices(objects)
    return np.split(points, ends[:-1])


def world_vertices(obj: ObjectState) -> FloatArray:
    """The object's polygon in table coordinates."""
    return world_polygons([obj])[0]


def edge_normals(polygon: FloatArray) -> FloatArray:
    """Unit outward normals of a counter-clockwise polygon's edges, edge i = (p_i, p_i+1).

    Written out element by element rather than with `np.roll`, `np.stack` and
    `np.linalg.norm`, whose call overhead on 4-8 vertices made up most of the initial-state
    sampler's time; the arithmetic is the same operations in the same order (each edge's
    difference, then sqrt(n_x² + n_y²)), so the normals are the same bits and every state
    set is drawn as before (`test_older_sets_are_drawn_bit_for_bit_as_they_were`).
    """
    edges = np.empty_like(polygon)
    np.subtract(polygon[1:], polygon[:-1], out=edges[:-1])
    np.subtract(polygon[:1], polygon[-1:], out=edges[-1:])
    normals = np.empty_like(edges)
    normals[:, 0] = edges[:, 1]
    np.negative(edges[:, 0], out=normals[:, 1])
    nx, ny = normals[:, 0], normals[:, 1]
    return normals / np.sqrt(nx * nx + ny * ny)[:, None]


def _axis_overlaps(
    a: FloatArray,
    b: FloatArray,
    b_normals: FloatArray | None,
    product: Callable[[FloatArray, FloatArray], FloatArray],
) -> FloatArray:
    """The two polygons' overlap along each edge normal (negative: separated there)."""
    axes = np.concatenate([edge_normals(a), edge_normals(b) if b_normals is None else b_normals])
    proj_a = product(a, axes.T)
    proj_b = product(b, axes.T)
    return np.asarray(
        np.minimum(proj_a.max(axis=0), proj_b.max(axis=0))
        - np.maximum(proj_a.min(axis=0), proj_b.min(axis=0))
    )


def penetration_depth(a: FloatArray, b: FloatArray, b_normals: FloatArray | None = None) -> float:
    """Depth of overlap of two convex polygons (0 when they do not overlap).

    By the separating-axis theorem the minimum overlap over all edge normals is the
    smallest translation that separates them. `b_normals` is `edge_normals(b)`, for a
    caller that tests many polygons against the same `b`. The projections are `matmul2`'s,
    so the depth is the same bits on every machine.
    """
    return float(max(0.0, _axis_overlaps(a, b, b_normals, matmul2).min()))


def polygons_overlap(
    a: FloatArray,
    b: FloatArray,
    b_normals: FloatArray | None = None,
    *,
    scale: float | None = None,
) -> bool:
    """``penetration_depth(a, b) > 0``, the same verdict on every machine, at BLAS's speed.

    The sampler asks this thousands of times a pile (each slide's bisection), and
    `matmul2` costs twenty times `@`. With M the largest |coordinate| of either polygon
    and u = 2^-53: any BLAS rounds a 2-term projection at most three times, so it lies
    within 3u(|a0 b0| + |a1 b1|) <= 6uM of the exact value (the axes are unit vectors),
    and two ways of computing it differ by less than 2^-49 M. An overlap subtracts two
    projections (rounding keeps the sign), so an overlap computed with `@` farther than
    2^-45 M from zero has the fused overlap's sign; only one within it (polygons touching
    to ~10^-12 cm, where a slide's bisection stops at ~10^-10) is computed again with
    `matmul2`. `scale`, when the caller knows one (its bounding circles), bounds M.
    """
    overlap = float(_axis_overlaps(a, b, b_normals, np.matmul).min())
    if scale is None:
        scale = max(float(np.abs(a).max()), float(np.abs(b).max()))
    bound = 2.0**-45 * scale
    if abs(overlap) > bound:
        return overlap > 0.0
    return penetration_depth(a, b, b_normals) > 0.0


def _point_segment_distances(
    points: FloatArray, starts: FloatArray, ends: FloatArray
) -> FloatArray:
    """Distance of every point to every segment: (n_points, n_segments)."""
    seg = ends - starts
    length2 = np.maximum((seg**2).sum(axis=1), 1e-18)
    rel = points[:, None, :] - starts[None, :, :]
    t = np.clip((rel * seg[None]).sum(axis=2) / length2[None], 0.0, 1.0)
    closest = starts[None] + t[..., None] * seg[None]
    return np.asarray(np.linalg.norm(points[:, None, :] - closest, axis=2))


def polygon_distance(a: FloatArray, b: FloatArray) -> float:
    """Gap between two convex polygons (0 when they touch or overlap)."""
    if polygons_overlap(a, b):
        return 0.0
    a_next, b_next = np.roll(a, -1, axis=0), np.roll(b, -1, axis=0)
    return float(
        min(
            _point_segment_distances(a, b, b_next).min(),
            _point_segment_distances(b, a, a_next).min(),
        )
    )


def point_polygon_distance(point: FloatArray, polygon: FloatArray) -> float:
    """Distance from a point to a convex polygon's boundary, negative inside."""
    nxt = np.roll(polygon, -1, axis=0)
    d = float(_point_segment_distances(point.reshape(1, 2), polygon, nxt).min())
    normals = edge_normals(polygon)
    inside = bool(np.all(((point - polygon) * normals).sum(axis=1) <= 0.0))
    return -d if inside else d


def polygon_area_centroid(polygon: FloatArray) -> tuple[float, FloatArray]:
    """Signed area and area centroid (shoelace formula)."""
    x, y = polygon[:, 0], polygon[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * float(cross.sum())
    cx = float(((x + xn) * cross).sum()) / (6.0 * area)
    cy = float(((y + yn) * cross).sum()) / (6.0 * area)
    return area, np.array([cx, cy])


def is_strictly_convex(polygon: FloatArray) -> bool:
    """True when every turn is a left turn of non-trivial size."""
    e1 = np.roll(polygon, -1, axis=0) - polygon
    e2 = np.roll(e1, -1, axis=0)
    cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    return bool(np.all(cross > 1e-3))


def random_convex_polygon(config: WorldConfig, rng: np.random.Generator) -> FloatArray:
    """A random convex polygon of about `2 * object_radius_cm` diameter, centred on its centroid.

    Vertices sit at jittered, evenly spread angles on a circle of jittered radius, so the
    shape varies while staying convex and roughly round (as the paper's cut-out objects).
    """
    low, high = config.vertex_range
    while True:
        n = int(rng.integers(low, high + 1))
        spacing = 2.0 * math.pi / n
        angles = rng.uniform(0.0, 2.0 * math.pi) + spacing * (
            np.arange(n) + rng.uniform(-0.3, 0.3, size=n)
        )
        jitter = config.object_radius_jitter
        radii = config.object_radius_cm * (1.0 + rng.uniform(-jitter, jitter, size=n))
        polygon = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
        if is_strictly_convex(polygon):
            _, centroid = polygon_area_centroid(polygon)
            return np.asarray(polygon - centroid)
