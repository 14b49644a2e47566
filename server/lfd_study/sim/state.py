"""`SceneState`: the complete, serialisable state of a singulation world.

The state is the source of truth: renderers, success checks, supervisors, the study store
and replays all read it, and `SingulationWorld.reset_to` rebuilds the physics from it.
JSON keeps every float exact (Python writes the shortest repr that round-trips), so a state
read back from disk restores bit for bit.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

Vec2 = tuple[float, float]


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
