"""The scripted supervisor: a state-feedback singulation policy.

Every call plans afresh from the state alone, so it labels any state, including the odd
ones a poorly trained robot drives into (RC sampling asks exactly that of a supervisor).

The plan, per call:

1. Candidate pushes: each object pushed along each of `directions` headings. A push needs
   a pre-push point just behind the object's bounding circle, clear of the other objects
   and within the arm's reach, and a push length after which the object's centre is
   `success_distance + target_margin` from every other centre. Pushes whose swept corridor
   runs into another object are penalised (that object would just be shoved along), as
   are pushes that end off the table or out of reach.
2. When the tip already touches an object, pushing it straight through its centre from
   where the tip is joins the candidates at no approach cost; every other candidate pays a
   switching penalty, which keeps the choice stable from step to step without memory.
3. The approach cost is the length of the shortest collision-free path of the tip to the
   pre-push point through a visibility graph of points ringed around the objects. Costs
   are evaluated lazily in order of a straight-line lower bound.
4. The control: push (full speed along the heading, steering back onto the line through
   the centre) when the tip is behind the object on that line; otherwise move towards the
   next waypoint of the path. Cartesian motions become joint increments through the arm's
   Jacobian, scaled so that the motion keeps its direction when a joint saturates.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import world_vertices
from lfd_study.sim.rollout import StatewisePolicy
from lfd_study.sim.state import SceneState
from lfd_study.sim.success import is_singulated
from lfd_study.supervisors.clearance import Edges

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SupervisorParams:
    """Tuning of the scripted supervisor (centimetres unless stated)."""

    directions: int = 16
    pre_push_gap_cm: float = 0.8
    clearance_cm: float = 0.4
    target_margin_cm: float = 1.5
    ring_points: int = 10
    ring_gap_cm: float = 1.5
    push_zone_slack_cm: float = 0.6
    push_lateral_tolerance_cm: float = 1.0
    push_steering_gain: float = 0.5
    contact_cm: float = 0.6
    corridor_radius_fraction: float = 0.85
    switch_penalty_cm: float = 4.0
    blocked_penalty_cm: float = 60.0
    infeasible_penalty_cm: float = 1000.0
    workspace_margin_cm: float = 1.0
    table_margin_cm: float = 2.0


@dataclass(frozen=True)
class _Candidates:
    """Candidate pushes, flattened: one row per (object, heading)."""

    obj: npt.NDArray[np.int64]
    heading: FloatArray  # (c, 2) unit push directions
    pre_push: FloatArray  # (c, 2) where the tip starts the push
    penalty: FloatArray  # push length plus penalties
    in_contact: npt.NDArray[np.bool_]


class ScriptedSupervisor(StatewisePolicy):
    """Deterministic state-feedback supervisor for the singulation task (no memory: the
    `reset` it inherits has nothing to forget)."""

    def __init__(self, config: WorldConfig, params: SupervisorParams | None = None) -> None:
        self.config = config
        self.params = params if params is not None else SupervisorParams()
        k = np.arange(self.params.directions) * (2.0 * math.pi / self.params.directions)
        self._headings = np.stack([np.cos(k), np.sin(k)], axis=1)
        m = (np.arange(self.params.ring_points) + 0.5) * (2.0 * math.pi / self.params.ring_points)
        self._ring = np.stack([np.cos(m), np.sin(m)], axis=1)

    # -- public -------------------------------------------------------------------------

    def select_action(self, state: SceneState) -> FloatArray:
        """Normalised control in [-1, 1]² for `state` (zero once an object is singulated)."""
        if is_singulated(state, self.config):
            return np.zeros(2)
        scene = _Scene.of(state, self.config)
        candidates = self._candidates(scene)
        graph = self._graph(scene)
        choice, waypoint, is_final = self._choose(scene, candidates, graph)
        i = int(candidates.obj[choice])
        heading = candidates.heading[choice]
        if candidates.in_contact[choice] or self._in_push_zone(scene, i, heading):
            return self._push(scene, i, heading)
        return self._move_towards(scene, waypoint, exact=is_final)

    # -- candidates ---------------------------------------------------------------------

    def _candidates(self, scene: _Scene) -> _Candidates:
        p, cfg = self.params, self.config
        n, k = len(scene.centers), len(self._headings)
        obj = np.repeat(np.arange(n), k)
        heading = np.tile(self._headings, (n, 1))
        standoff = scene.radii[obj] + cfg.gripper_radius_cm + p.pre_push_gap_cm
        pre_push = scene.centers[obj] - heading * standoff[:, None]
        in_contact = np.zeros(len(obj), dtype=bool)

        touched = scene.touched_object(p.contact_cm)
        if touched is not None:
            towards = scene.centers[touched] - scene.gripper
            norm = float(np.linalg.norm(towards))
            if norm > 1e-9:
                obj = np.append(obj, touched)
                heading = np.vstack([heading, towards / norm])
                pre_push = np.vstack([pre_push, scene.gripper])
                in_contact = np.append(in_contact, True)

        length = self._push_lengths(scene, obj, heading)
        penalty = length + p.blocked_penalty_cm * self._blocked(scene, obj, heading, length)
        clear = scene.edges.point_distances(pre_push)
        clear[np.arange(len(obj)), obj] = np.inf
        free = clear.min(axis=1) >= cfg.gripper_radius_cm + p.clearance_cm
        free |= in_contact
        gripper_end = pre_push + heading * length[:, None]
        object_end = scene.centers[obj] + heading * length[:, None]
        feasible = (
            free
            & self._reachable(pre_push)
            & self._reachable(gripper_end)
            & self._on_table(object_end, scene.radii[obj])
        )
        penalty = penalty + p.infeasible_penalty_cm * ~feasible
        if touched is not None:
            penalty = penalty + p.switch_penalty_cm * ~in_contact
        return _Candidates(obj, heading, pre_push, penalty, in_contact)

    def _push_lengths(
        self, scene: _Scene, obj: npt.NDArray[np.int64], heading: FloatArray
    ) -> FloatArray:
        """How far each object must travel along its heading to clear every other centre."""
        target = self.config.success_distance_cm + self.params.target_margin_cm
        rel = scene.centers[obj][:, None, :] - scene.centers[None, :, :]  # (c, n, 2)
        along = (rel * heading[:, None, :]).sum(axis=2)
        disc = along**2 - (rel**2).sum(axis=2) + target**2
        root = np.where(disc > 0.0, -along + np.sqrt(np.maximum(disc, 0.0)), 0.0)
        root[np.arange(len(obj)), obj] = 0.0
        return np.asarray(np.maximum(root, 0.0).max(axis=1))

    def _blocked(
        self, scene: _Scene, obj: npt.NDArray[np.int64], heading: FloatArray, length: FloatArray
    ) -> npt.NDArray[np.bool_]:
        """Whether another object sits in the corridor the pushed object sweeps."""
        rel = scene.centers[None, :, :] - scene.centers[obj][:, None, :]  # (c, n, 2)
        along = (rel * heading[:, None, :]).sum(axis=2)
        across = np.abs(rel[..., 0] * heading[:, None, 1] - rel[..., 1] * heading[:, None, 0])
        body = self.params.corridor_radius_fraction * scene.mean_radii
        reach = body[obj][:, None] + body[None, :]
        hit = (along > 0.0) & (along < length[:, None] + reach) & (across < reach)
        hit[np.arange(len(obj)), obj] = False
        return np.asarray(hit.any(axis=1))

    def _reachable(self, points: FloatArray) -> npt.NDArray[np.bool_]:
        cfg, margin = self.config, self.params.workspace_margin_cm
        dx = points[:, 0] - cfg.base_position_cm[0]
        dy = points[:, 1] - cfg.base_position_cm[1]
        rotation, extension = np.arctan2(-dx, dy), np.hypot(dx, dy)
        low_e, high_e = cfg.extension_limits_cm
        low_r, high_r = cfg.rotation_limits_rad
        slack = margin / np.maximum(extension, 1.0)
        return np.asarray(
            (extension >= low_e + margin)
            & (extension <= high_e - margin)
            & (rotation >= low_r + slack)
            & (rotation <= high_r - slack)
        )

    def _on_table(self, centers: FloatArray, radii: FloatArray) -> npt.NDArray[np.bool_]:
        low = radii + self.params.table_margin_cm
        high = self.config.table_size_cm - low
        return np.asarray(
            (centers[:, 0] >= low)
            & (centers[:, 0] <= high)
            & (centers[:, 1] >= low)
            & (centers[:, 1] <= high)
        )

    # -- approach paths -----------------------------------------------------------------

    def _graph(self, scene: _Scene) -> _Graph:
        cfg, p = self.config, self.params
        rings = [
            c + self._ring * (r + cfg.gripper_radius_cm + p.ring_gap_cm)
            for c, r in zip(scene.centers, scene.radii, strict=True)
        ]
        nodes = np.concatenate(rings)
        clear = scene.edges.point_distances(nodes).min(axis=1)
        keep = (clear >= cfg.gripper_radius_cm + p.clearance_cm) & self._reachable(nodes)
        return _Graph.build(
            scene, nodes[keep], self._path_clearance(), self._start_clearance(scene)
        )

    def _path_clearance(self) -> float:
        return self.config.gripper_radius_cm + 0.5 * self.params.clearance_cm

    def _start_clearance(self, scene: _Scene) -> FloatArray:
        """Clearance the first leg needs: the usual, or what the tip has now if it is closer."""
        now = scene.edges.point_distances(scene.gripper[None])[0]
        return np.asarray(np.minimum(self._path_clearance(), now - 0.05))

    def _choose(
        self, scene: _Scene, candidates: _Candidates, graph: _Graph
    ) -> tuple[int, FloatArray, bool]:
        """Best candidate by approach cost plus penalty, with its next waypoint."""
        lower = np.linalg.norm(candidates.pre_push - scene.gripper, axis=1) + candidates.penalty
        order = np.argsort(lower, kind="stable")
        best, best_cost = int(order[0]), math.inf
        best_waypoint, best_final = candidates.pre_push[order[0]], True
        for index in order:
            index = int(index)
            if lower[index] >= best_cost:
                break
            if candidates.in_contact[index]:
                cost, waypoint, final = 0.0, scene.gripper, True
            else:
                cost, waypoint, final = graph.route(candidates.pre_push[index])
            total = cost + float(candidates.penalty[index])
            if total < best_cost:
                best, best_cost, best_waypoint, best_final = index, total, waypoint, final
        return best, best_waypoint, best_final

    # -- controls -----------------------------------------------------------------------

    def _in_push_zone(self, scene: _Scene, i: int, heading: FloatArray) -> bool:
        rel = scene.gripper - scene.centers[i]
        along = float(rel @ heading)
        across = float(rel[0] * heading[1] - rel[1] * heading[0])
        standoff = scene.radii[i] + self.config.gripper_radius_cm + self.params.pre_push_gap_cm
        return (
            -standoff - self.params.push_zone_slack_cm <= along < 0.0
            and abs(across) <= self.params.push_lateral_tolerance_cm
        )

    def _push(self, scene: _Scene, i: int, heading: FloatArray) -> FloatArray:
        rel = scene.gripper - scene.centers[i]
        across = float(rel[0] * heading[1] - rel[1] * heading[0])
        normal = np.array([heading[1], -heading[0]])
        motion = heading * 2.0 - normal * across * self.params.push_steering_gain
        return self._move(scene, motion, exact=False)

    def _move_towards(self, scene: _Scene, waypoint: FloatArray, exact: bool) -> FloatArray:
        return self._move(scene, waypoint - scene.gripper, exact=exact)

    def _move(self, scene: _Scene, motion: FloatArray, exact: bool) -> FloatArray:
        """Joint increments that move the tip by `motion` (or as far as the bounds allow)."""
        rotation, extension = scene.joints
        c, s = math.cos(rotation), math.sin(rotation)
        d_rotation = (-c * motion[0] - s * motion[1]) / max(extension, 1e-6)
        d_extension = -s * motion[0] + c * motion[1]
        scale = self.config.bounds.scale
        control = np.array([d_rotation / scale[0], d_extension / scale[1]])
        largest = float(np.abs(control).max())
        if largest < 1e-12:
            return np.zeros(2)
        if largest > 1.0 or not exact:
            control = control / largest
        return np.asarray(np.clip(control, -1.0, 1.0))


@dataclass(frozen=True)
class _Scene:
    """What the supervisor reads from a state, as arrays."""

    centers: FloatArray
    radii: FloatArray  # circumscribed
    mean_radii: FloatArray
    edges: Edges
    gripper: FloatArray
    joints: tuple[float, float]
    gripper_radius: float

    @classmethod
    def of(cls, state: SceneState, config: WorldConfig) -> _Scene:
        local = [np.linalg.norm(np.asarray(o.vertices), axis=1) for o in state.objects]
        return cls(
            centers=np.asarray(state.centers, dtype=np.float64),
            radii=np.array([r.max() for r in local]),
            mean_radii=np.array([r.mean() for r in local]),
            edges=Edges.of([world_vertices(o) for o in state.objects]),
            gripper=np.asarray(state.robot.gripper_position, dtype=np.float64),
            joints=(state.robot.rotation, state.robot.extension),
            gripper_radius=config.gripper_radius_cm,
        )

    def touched_object(self, contact_cm: float) -> int | None:
        """The object the tip touches (within `contact_cm` of its surface), if any."""
        distance = self.edges.point_distances(self.gripper[None])[0] - self.gripper_radius
        nearest = int(np.argmin(distance))
        return nearest if distance[nearest] <= contact_cm else None


@dataclass(frozen=True)
class _Graph:
    """Visibility graph of waypoints with shortest distances from the tip."""

    scene: _Scene
    nodes: FloatArray
    distance: FloatArray  # from the tip to each node
    first_hop: FloatArray  # (n, 2) the first point to head for on the way to each node
    clearance: float
    start_clearance: FloatArray

    @classmethod
    def build(
        cls, scene: _Scene, nodes: FloatArray, clearance: float, start_clearance: FloatArray
    ) -> _Graph:
        n = len(nodes)
        if n == 0:
            return cls(scene, nodes, np.zeros(0), np.zeros((0, 2)), clearance, start_clearance)
        start = np.repeat(scene.gripper[None], n, axis=0)
        from_tip = (scene.edges.segment_distances(start, nodes) >= start_clearance).all(axis=1)
        a, b = np.triu_indices(n, k=1)
        visible = (scene.edges.segment_distances(nodes[a], nodes[b]) >= clearance).all(axis=1)
        length = np.linalg.norm(nodes[a] - nodes[b], axis=1)
        neighbours: list[list[tuple[int, float]]] = [[] for _ in range(n)]
        for u, v, w in zip(a[visible], b[visible], length[visible], strict=True):
            neighbours[int(u)].append((int(v), float(w)))
            neighbours[int(v)].append((int(u), float(w)))

        distance = np.full(n, np.inf)
        first_hop = np.zeros((n, 2))
        heap: list[tuple[float, int]] = []
        for v in np.flatnonzero(from_tip):
            distance[v] = float(np.linalg.norm(nodes[v] - scene.gripper))
            first_hop[v] = nodes[v]
            heapq.heappush(heap, (float(distance[v]), int(v)))
        while heap:
            d, u = heapq.heappop(heap)
            if d > distance[u]:
                continue
            for v, w in neighbours[u]:
                if d + w < distance[v]:
                    distance[v] = d + w
                    first_hop[v] = first_hop[u]
                    heapq.heappush(heap, (d + w, v))
        return cls(scene, nodes, distance, first_hop, clearance, start_clearance)

    def route(self, target: FloatArray) -> tuple[float, FloatArray, bool]:
        """(path length, next waypoint, whether that waypoint is the target itself)."""
        edges, tip = self.scene.edges, self.scene.gripper
        direct = edges.segment_distances(tip[None], target[None])
        if bool((direct >= self.start_clearance).all()):
            return float(np.linalg.norm(target - tip)), target, True
        reached = np.flatnonzero(np.isfinite(self.distance))
        if len(reached) == 0:
            return math.inf, target, True
        ends = np.repeat(target[None], len(reached), axis=0)
        seen = (edges.segment_distances(self.nodes[reached], ends) >= self.clearance).all(axis=1)
        if not seen.any():
            return math.inf, target, True
        via = reached[seen]
        total = self.distance[via] + np.linalg.norm(self.nodes[via] - target, axis=1)
        best = int(via[int(np.argmin(total))])
        return float(total.min()), self.first_hop[best], False
