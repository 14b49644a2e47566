"""Configuration of the singulation world.

Everything the simulator needs is a field here, so that one frozen value pins a world down
completely (and can be stored next to a study's data with `to_dict`). Units: centimetres,
radians inside the world, kilograms and seconds; the control bounds keep the paper's units
(degrees and centimetres per control step).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ControlBounds:
    """Largest change per control step of each joint (the paper: ±1.5°, ±1 cm).

    Policies and supervisors speak normalised controls in [-1, 1]²; these bounds turn them
    into physical joint increments and back.
    """

    rotation_deg: float = 1.5
    extension_cm: float = 1.0

    def __post_init__(self) -> None:
        if self.rotation_deg <= 0 or self.extension_cm <= 0:
            raise ValueError("control bounds must be positive")

    @property
    def scale(self) -> FloatArray:
        """Physical size of a unit normalised control: [rad, cm]."""
        return np.array([math.radians(self.rotation_deg), self.extension_cm])

    def to_physical(self, normalised: npt.ArrayLike) -> FloatArray:
        """Clip a normalised control to [-1, 1]² and scale it to [drotation_rad, dextension_cm]."""
        control = np.asarray(normalised, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(control)):
            raise ValueError(f"control must be finite, got {control!r}")
        return np.clip(control, -1.0, 1.0) * self.scale

    def to_normalised(self, physical: npt.ArrayLike) -> FloatArray:
        """Inverse of `to_physical` (clipped to [-1, 1]², so out-of-bound moves saturate)."""
        control = np.asarray(physical, dtype=np.float64).reshape(2)
        return np.clip(control / self.scale, -1.0, 1.0)


@dataclass(frozen=True)
class WorldConfig:
    """The table, the robot, the objects, the physics and the task of one world.

    Geometry (seen from above, y away from the robot): the table spans
    [0, table_size_cm]²; the robot's base sits on the near edge at `base_position_cm`; its
    arm points along +y at rotation 0 (positive rotation turns it counter-clockwise), and
    the gripper tip lies `extension` centimetres from the base. Joint limits keep the tip
    on the table.
    """

    table_size_cm: float = 120.0
    base_position_cm: tuple[float, float] = (60.0, 0.0)
    rotation_limits_rad: tuple[float, float] = (-math.radians(35.0), math.radians(35.0))
    extension_limits_cm: tuple[float, float] = (15.0, 90.0)
    home_rotation_rad: float = 0.0
    home_extension_cm: float = 25.0

    n_objects: int = 4
    object_radius_cm: float = 5.0
    object_radius_jitter: float = 0.12
    vertex_range: tuple[int, int] = (4, 7)
    object_mass_kg: float = 0.3
    ground_friction: float = 0.5
    contact_friction: float = 0.3

    gripper_radius_cm: float = 1.5
    gripper_mass_kg: float = 1.0
    gripper_max_force: float = 3000.0
    gripper_block_tolerance_cm: float = 0.5

    gravity_cm_s2: float = 981.0
    physics_dt: float = 0.005
    substeps: int = 20
    control_hz: float = 10.0
    solver_iterations: int = 10
    collision_slop_cm: float = 0.05
    wall_thickness_cm: float = 2.0

    contact_gap_cm: float = 0.02

    horizon: int = 100
    success_distance_cm: float = 10.0
    bounds: ControlBounds = field(default_factory=ControlBounds)
    policy_resolution: int = 64

    def __post_init__(self) -> None:
        if abs(self.physics_dt * self.substeps * self.control_hz - 1.0) > 1e-9:
            raise ValueError("physics_dt * substeps must equal one control period 1/control_hz")
        low, high = self.vertex_range
        if not 3 <= low <= high:
            raise ValueError(f"vertex_range must satisfy 3 <= low <= high, got {self.vertex_range}")
        if self.rotation_limits_rad[0] >= self.rotation_limits_rad[1]:
            raise ValueError("rotation limits must be increasing")
        if not 0 < self.extension_limits_cm[0] < self.extension_limits_cm[1]:
            raise ValueError("extension limits must be positive and increasing")
        if self.n_objects < 2:
            raise ValueError("singulation needs at least two objects")
        if self.horizon < 1 or self.policy_resolution < 8:
            raise ValueError("horizon must be >= 1 and policy_resolution >= 8")

    @property
    def control_period_s(self) -> float:
        """Seconds of simulated time per control step."""
        return 1.0 / self.control_hz

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (tuples become lists)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> WorldConfig:
        """Rebuild a config from `to_dict` output; unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown WorldConfig fields: {sorted(unknown)}")
        values: dict[str, Any] = {}
        for name, value in data.items():
            if name == "bounds":
                values[name] = ControlBounds(**value) if isinstance(value, dict) else value
            elif isinstance(value, list):
                values[name] = tuple(value)
            else:
                values[name] = value
        return cls(**values)
