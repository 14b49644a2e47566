"""Vectorised clearance queries against the scene's polygons, for the supervisor's planning.

All functions take the polygons' edges stacked as `Edges` (start points, end points and the
index of the polygon each edge belongs to) so that one numpy expression answers many
queries at once: the supervisor asks a few thousand of them per control step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Edges:
    """Edges of several convex, counter-clockwise polygons."""

    starts: FloatArray  # (m, 2)
    ends: FloatArray  # (m, 2)
    owner: IntArray  # (m,) polygon index
    normals: FloatArray  # (m, 2) outward unit normals
    n_polygons: int

    @classmethod
    def of(cls, polygons: list[FloatArray]) -> Edges:
        starts = np.concatenate(polygons)
        ends = np.concatenate([np.roll(p, -1, axis=0) for p in polygons])
        owner = np.concatenate([np.full(len(p), i, dtype=np.int64) for i, p in enumerate(polygons)])
        direction = ends - starts
        normals = np.stack([direction[:, 1], -direction[:, 0]], axis=1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        return cls(starts, ends, owner, normals, len(polygons))

    def _per_polygon_min(self, values: FloatArray) -> FloatArray:
        """(q, m) per-edge values -> (q, n_polygons) minimum over each polygon's edges."""
        out = np.full((values.shape[0], self.n_polygons), np.inf)
        for i in range(self.n_polygons):
            out[:, i] = values[:, self.owner == i].min(axis=1)
        return out

    def point_distances(self, points: FloatArray) -> FloatArray:
        """(q, n_polygons) distance from each point to each polygon, negative inside."""
        seg = self.ends - self.starts
        length2 = (seg**2).sum(axis=1)
        rel = points[:, None, :] - self.starts[None]
        t = np.clip((rel * seg[None]).sum(axis=2) / length2[None], 0.0, 1.0)
        gap = np.linalg.norm(rel - t[..., None] * seg[None], axis=2)
        distance = self._per_polygon_min(gap)
        outside = (rel * self.normals[None]).sum(axis=2) > 0.0
        inside = np.ones_like(distance, dtype=bool)
        for i in range(self.n_polygons):
            inside[:, i] = ~outside[:, self.owner == i].any(axis=1)
        return np.where(inside, -distance, distance)

    def segment_distances(self, a: FloatArray, b: FloatArray) -> FloatArray:
        """(q, n_polygons) distance from each segment a[k]-b[k] to each polygon's boundary.

        A segment that crosses an edge has distance 0; one wholly inside a polygon is not
        detected, which cannot happen for segments whose end points are outside.
        """
        p, r = a[:, None, :], (b - a)[:, None, :]
        q, s = self.starts[None], (self.ends - self.starts)[None]
        qp = q - p
        denom = _cross(r, s)
        safe = np.where(np.abs(denom) < 1e-12, 1.0, denom)
        t = _cross(qp, s) / safe
        u = _cross(qp, r) / safe
        crosses = (np.abs(denom) >= 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
        gap = np.minimum(
            np.minimum(_point_to_segment(p, q, q + s), _point_to_segment(p + r, q, q + s)),
            np.minimum(_point_to_segment(q, p, p + r), _point_to_segment(q + s, p, p + r)),
        )
        return self._per_polygon_min(np.where(crosses, 0.0, gap))


def _cross(u: FloatArray, v: FloatArray) -> FloatArray:
    return np.asarray(u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0])


def _point_to_segment(point: FloatArray, start: FloatArray, end: FloatArray) -> FloatArray:
    seg = end - start
    length2 = np.maximum((seg**2).sum(axis=-1), 1e-18)
    t = np.clip(((point - start) * seg).sum(axis=-1) / length2, 0.0, 1.0)
    return np.asarray(np.linalg.norm(point - (start + t[..., None] * seg), axis=-1))
