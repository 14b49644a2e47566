"""`SceneState`: the complete, serialisable state of a singulation world.

The state is the source of truth: renderers, success checks, supervisors, the study store
and replays all read it, and `SingulationWorld.reset_to` rebuilds the physics from it.
JSON keeps every float exact (Python writes the shortest repr that round-trips), so a state
read back from disk restores bit for bit.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from typing import Any

Vec2 = tuple[float, float]

_repr = float.__repr__
#: id(vertices tuple) -> (the tuple, its JSON, the last pose, that object's JSON): a world
#: hands out the same vertices tuple for an object at every step of an episode, and the
#: vertices are most of a state's numbers.
_OBJECT_JSON: dict[int, tuple[tuple[Vec2, ...], str, bytes, str]] = {}
_POSE = struct.Struct("6d")
_OBJECT_JSON_MAX = 4096


def _vec2(value: Any) -> Vec2:
    x, y = value
    return (float(x), float(y))


@dataclass(frozen=True, slots=True)
class ObjectState:
    """One rigid convex polygon: its shape in its own frame and its planar pose and twist.

    `vertices` are counter-clockwise about the body's centre of mass (the body origin).
    """

    vertices: tuple[Vec2, ...]
    position: Vec2
    angle: float
    velocity: Vec2 = (0.0, 0.0)
    angular_velocity: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "vertices": [list(v) for v in self.vertices],
            "position": list(self.position),
            "angle": self.angle,
            "velocity": list(self.velocity),
            "angular_velocity": self.angular_velocity,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ObjectState:
        """Inverse of `to_dict`."""
        return cls(
            vertices=tuple(_vec2(v) for v in data["vertices"]),
            position=_vec2(data["position"]),
            angle=float(data["angle"]),
            velocity=_vec2(data.get("velocity", (0.0, 0.0))),
            angular_velocity=float(data.get("angular_velocity", 0.0)),
        )


@dataclass(frozen=True, slots=True)
class RobotState:
    """The arm's joints and its gripper tip.

    `rotation` (rad) and `extension` (cm) are the joint readings. The tip is a separate
    physical body that follows them through a force-limited joint; `gripper_position` is
    where it actually is (it lags a fraction of a millimetre, or stays put when blocked)
    and `gripper_velocity` how it moves.
    """

    rotation: float
    extension: float
    gripper_position: Vec2
    gripper_velocity: Vec2 = (0.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "rotation": self.rotation,
            "extension": self.extension,
            "gripper_position": list(self.gripper_position),
            "gripper_velocity": list(self.gripper_velocity),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RobotState:
        """Inverse of `to_dict`."""
        return cls(
            rotation=float(data["rotation"]),
            extension=float(data["extension"]),
            gripper_position=_vec2(data["gripper_position"]),
            gripper_velocity=_vec2(data.get("gripper_velocity", (0.0, 0.0))),
        )


@dataclass(frozen=True, slots=True)
class SceneState:
    """Everything needed to continue a singulation episode: step count, robot, objects."""

    step: int
    robot: RobotState
    objects: tuple[ObjectState, ...]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "step": self.step,
            "robot": self.robot.to_dict(),
            "objects": [o.to_dict() for o in self.objects],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SceneState:
        """Inverse of `to_dict`."""
        return cls(
            step=int(data["step"]),
            robot=RobotState.from_dict(data["robot"]),
            objects=tuple(ObjectState.from_dict(o) for o in data["objects"]),
        )

    def to_json(self) -> str:
        """Compact JSON; floats round-trip exactly."""
        return json.dumps(self.to_dict(), separators=(",", ":"), allow_nan=False)

    def to_canonical_json(self) -> str:
        """``json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"),
        allow_nan=False)``, byte for byte, in a fifth of the time.

        The study stores every executed step's state in this form and hashes it, so it must
        equal the generic encoder's bytes exactly (a resend is compared by digest): it is
        written out with the same float repr, and any state it cannot vouch for (a number
        that is not a float, NaN or infinity) goes through `json.dumps` itself. At 40 live
        sessions serialising states was half the write path's CPU (issue 14).
        ``tests/sim/test_state_canonical_json.py`` checks it against `json.dumps`.
        """
        try:
            return _canonical_scene(self)
        except _NotPlainError:
            return json.dumps(
                self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False
            )

    @classmethod
    def from_json(cls, text: str) -> SceneState:
        """Inverse of `to_json`."""
        data = json.loads(text)
        if not isinstance(data, dict):
            raise ValueError("a SceneState JSON document must be an object")
        return cls.from_dict(data)

    @property
    def centers(self) -> list[Vec2]:
        """Object centres of mass, in order."""
        return [o.position for o in self.objects]


class _NotPlainError(Exception):
    """A state the fast encoder does not write itself (see `SceneState.to_canonical_json`)."""


def _floats(*values: float) -> list[str]:
    for x in values:
        if type(x) is not float or not math.isfinite(x):
            raise _NotPlainError
    return [_repr(x) for x in values]


def _object_json(o: ObjectState) -> str:
    """One object's JSON; the vertices' text is kept per object, and so is the last pose's
    (an object at rest, most of them at most steps, has the same pose as one step before)."""
    vertices = o.vertices
    angle, spin = o.angle, o.angular_velocity
    try:
        (px, py), (vx, vy) = o.position, o.velocity
    except (TypeError, ValueError):
        raise _NotPlainError from None
    # Spelled out rather than all(...) over a generator: this runs for every object of every
    # stored step, and the generator cost as much as the rest of a cache hit.
    if not (
        type(angle) is float
        and type(spin) is float
        and type(px) is float
        and type(py) is float
        and type(vx) is float
        and type(vy) is float
    ):
        raise _NotPlainError
    pose = (angle, spin, px, py, vx, vy)
    # Compared as bytes, not as floats: 0.0 == -0.0, but they are written differently.
    key = _POSE.pack(angle, spin, px, py, vx, vy)
    entry = _OBJECT_JSON.get(id(vertices))
    if entry is not None and entry[0] is vertices:
        if entry[2] == key:
            return entry[3]
        vertices_text = entry[1]
    else:
        pairs = []
        for pair in vertices:
            if type(pair) is not tuple or len(pair) != 2:
                raise _NotPlainError
            x, y = _floats(*pair)
            pairs.append(f"[{x},{y}]")
        vertices_text = "[" + ",".join(pairs) + "]"
    a, w, x, y, u, v = _floats(*pose)
    text = (
        f'{{"angle":{a},"angular_velocity":{w},"position":[{x},{y}],'
        f'"velocity":[{u},{v}],"vertices":{vertices_text}}}'
    )
    if len(_OBJECT_JSON) >= _OBJECT_JSON_MAX:
        _OBJECT_JSON.clear()
    # The entry holds the tuple, so its id cannot be reused by another while it is here.
    _OBJECT_JSON[id(vertices)] = (vertices, vertices_text, key, text)
    return text


def _canonical_scene(state: SceneState) -> str:
    if type(state.step) is not int:
        raise _NotPlainError
    parts = [_object_json(o) for o in state.objects]
    r = state.robot
    (gx, gy), (gvx, gvy) = r.gripper_position, r.gripper_velocity
    e, gx_, gy_, gvx_, gvy_, rot = _floats(r.extension, gx, gy, gvx, gvy, r.rotation)
    return (
        f'{{"objects":[{",".join(parts)}],"robot":{{"extension":{e},'
        f'"gripper_position":[{gx_},{gy_}],"gripper_velocity":[{gvx_},{gvy_}],'
        f'"rotation":{rot}}},"step":{int.__repr__(state.step)}}}'
    )
