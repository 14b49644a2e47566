"""`SingulationWorld`: the pymunk physics of the singulation task.

Design notes (why it is built this way):

* The gripper tip is the only part of the robot that collides: the arm passes over the
  objects, so only the tip has a shape.
* The tip is driven the way pymunk's `examples/tank.py` drives its tank: a kinematic
  *control body* moves exactly along the commanded path, set by velocity, and the tip (a
  dynamic disc) follows it through a stiff, force-limited `PivotJoint`. Pymunk therefore
  resolves every contact, and when the tip squeezes an object against a wall or a jammed
  pile it stalls instead of driving an infinite-mass body into static geometry (which a
  purely kinematic tip would do, without bound). The tip moves at most ~0.15 cm per 5 ms
  sub-step, far less than its radius, so it cannot tunnel.
* Ground friction: every object is tied to the static body by a `PivotJoint` and a
  `GearJoint` with `max_bias = 0` and `max_force` = Coulomb friction force / torque, so
  objects stop within a few centimetres once nothing pushes them. Friction between bodies
  lives on the shapes.
* Joint readings: the arm is position controlled and reaches its targets, so a control
  step sets the joints to the (limit-clamped) target, unless the tip fell more than
  `gripper_block_tolerance_cm` behind (blocked); then the joints read where the tip is, as
  encoders of a stalled arm would, and commands do not wind up.
* Determinism: `reset_to` rebuilds the space from scratch in a fixed order, so
  `reset_to(s)` followed by the same controls gives the same states bit for bit, every
  time, on any machine with the same pymunk build. Between resets the space persists (a
  rebuild per step would cost more than the physics); a state captured mid-episode and
  restored therefore continues identically to every other restore of it, while the
  original run may differ from it in the last bits because pymunk warm-starts its solver
  from impulses that a `SceneState` does not hold. Replays start from the stored initial
  state and are exact.
* Sub-steps: `Space.step` wraps chipmunk's `cpSpaceStep` in Python bookkeeping (a mass
  check of new bodies, deferred adds and removes, post-step callbacks) that costs about as
  much as the physics of this small scene. The world uses none of those, so a control
  step calls `Space.step` once, which settles the bookkeeping, and chipmunk directly for
  its other sub-steps: the same C calls in the same order, hence the same states bit for
  bit (a test compares the two paths). Those sub-steps and the state's reads go through
  `chipmunk_calls`, which keeps the GIL (cffi gives it up at each of ~40 calls a step, and
  beside the web server's database threads the step then waited for it back each time).
* Freeing: every pymunk body, shape and constraint keeps a cffi handle to itself (so that
  chipmunk's user data can find it), a reference cycle that only the cyclic garbage
  collector breaks. A web server that starts a dozen episodes a second then frees their
  worlds in bursts: with 40 live sessions four full collections found 51 512 such
  objects and the longest stopped the event loop for 34 ms, since each of their C
  destructors gives up the GIL (docs/operations.md, "Memory"). So a world frees its
  physics itself, the moment it is dropped or reset (`_free_physics`): the parts leave the
  space and their self-handles go, and reference counting frees them at once.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
import numpy.typing as npt
import pymunk

from lfd_study.sim import chipmunk_calls as _chipmunk
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import forward_kinematics, inverse_kinematics
from lfd_study.sim.state import ObjectState, RobotState, SceneState
from lfd_study.sim.success import is_singulated_centers

#: The attributes in which pymunk objects keep their cffi handle to themselves (7.x:
#: bodies and constraints `_data_handle`, shapes `_h`); `tests/sim/test_world.py` fails
#: if a release leaves any part for the cyclic collector.
_SELF_HANDLES = ("_data_handle", "_h")


def _clip(value: float, limits: tuple[float, float]) -> float:
    return min(max(value, limits[0]), limits[1])


def _physical_control(control: npt.ArrayLike, config: WorldConfig) -> tuple[float, float]:
    """`ControlBounds.to_physical` without numpy: the same clip and scale, in the hot loop."""
    values = control if isinstance(control, np.ndarray) else np.asarray(control, dtype=np.float64)
    if values.shape != (2,):
        values = values.reshape(2)
    rotation, extension = float(values[0]), float(values[1])
    if not (math.isfinite(rotation) and math.isfinite(extension)):
        raise ValueError(f"control must be finite, got {values!r}")
    bounds = config.bounds
    return (
        min(max(rotation, -1.0), 1.0) * math.radians(bounds.rotation_deg),
        min(max(extension, -1.0), 1.0) * bounds.extension_cm,
    )


def home_robot_state(config: WorldConfig) -> RobotState:
    """The robot at rest in its home pose."""
    rotation, extension = config.home_rotation_rad, config.home_extension_cm
    return RobotState(
        rotation=rotation,
        extension=extension,
        gripper_position=forward_kinematics(config, rotation, extension),
    )


class SingulationWorld:
    """The physical world: a 2-DOF arm's gripper tip pushing convex polygons on a table."""

    def __init__(self, config: WorldConfig) -> None:
        self.config = config
        self._space = pymunk.Space()
        #: Each object's body as chipmunk's address (the space holds the body) and its
        #: polygon; the addresses, read once per reset, are what the hot calls take
        #: (`chipmunk_calls`), as are the space's and the gripper's.
        self._objects: list[tuple[int, tuple[tuple[float, float], ...]]] = []
        self._space_address = self._gripper_address = 0
        self._control_body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self._gripper = pymunk.Body(1.0, float("inf"))
        self._rotation = config.home_rotation_rad
        self._extension = config.home_extension_cm
        self._step = 0
        self._ready = False

    def __del__(self) -> None:
        # Nothing else holds the physics (the `space` property is for diagnostics), so it
        # can go now rather than at the next full collection (module notes, "Freeing").
        with contextlib.suppress(Exception):  # an interpreter shutting down has no pymunk
            self._free_physics()

    # -- construction -------------------------------------------------------------------

    def _free_physics(self) -> None:
        """Take every part out of the space and drop its self-handle (module notes)."""
        space = self._space
        parts: list[pymunk.Body | pymunk.Shape | pymunk.Constraint] = [
            *space.constraints,
            *space.shapes,
            *space.bodies,
        ]
        if parts:
            space.remove(*parts)
        # Bodies never added to a space (a world not yet reset) hold the same cycle.
        others = (space._static_body, self._control_body, self._gripper)
        for part in (*parts, *others):
            if part is not None:
                for name in _SELF_HANDLES:
                    vars(part).pop(name, None)
        self._objects = []
        self._space_address = self._gripper_address = 0
        self._ready = False

    def reset_to(self, state: SceneState) -> None:
        """Rebuild the physics from `state` (deterministically: same state, same space)."""
        cfg = self.config
        self._free_physics()
        space = pymunk.Space()
        space.iterations = cfg.solver_iterations
        space.collision_slop = cfg.collision_slop_cm
        self._add_walls(space)

        self._objects = []
        for obj in state.objects:
            body = self._add_object(space, obj)
            self._objects.append((_chipmunk.address(body._body), obj.vertices))

        robot = state.robot
        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        control.position = forward_kinematics(cfg, robot.rotation, robot.extension)
        gripper = pymunk.Body(cfg.gripper_mass_kg, float("inf"))
        gripper.position = robot.gripper_position
        gripper.velocity = robot.gripper_velocity
        tip = pymunk.Circle(gripper, cfg.gripper_radius_cm)
        tip.friction = cfg.contact_friction
        drive = pymunk.PivotJoint(control, gripper, (0.0, 0.0), (0.0, 0.0))
        drive.max_force = cfg.gripper_max_force
        # Half of any tracking error is corrected per sub-step: stiff, without jitter.
        drive.error_bias = 0.5 ** (1.0 / cfg.physics_dt)
        space.add(control, gripper, tip, drive)

        self._space = space
        self._control_body = control
        self._gripper = gripper
        self._space_address = _chipmunk.address(space._space)
        self._gripper_address = _chipmunk.address(gripper._body)
        self._rotation = robot.rotation
        self._extension = robot.extension
        self._step = state.step
        self._ready = True

    def _add_walls(self, space: pymunk.Space) -> None:
        size, half = self.config.table_size_cm, self.config.wall_thickness_cm / 2.0
        corners = [(-half, -half), (size + half, -half), (size + half, size + half)]
        corners.append((-half, size + half))
        for i, start in enumerate(corners):
            wall = pymunk.Segment(space.static_body, start, corners[(i + 1) % 4], half)
            wall.friction = self.config.contact_friction
            space.add(wall)

    def _add_object(self, space: pymunk.Space, obj: ObjectState) -> pymunk.Body:
        cfg = self.config
        mass = cfg.object_mass_kg
        moment = pymunk.moment_for_poly(mass, obj.vertices)
        body = pymunk.Body(mass, moment)
        body.position = obj.position
        body.angle = obj.angle
        body.velocity = obj.velocity
        body.angular_velocity = obj.angular_velocity
        shape = pymunk.Poly(body, obj.vertices)
        shape.friction = cfg.contact_friction
        friction_force = cfg.ground_friction * mass * cfg.gravity_cm_s2
        mean_radius = float(np.mean([math.hypot(x, y) for x, y in obj.vertices]))
        slide = pymunk.PivotJoint(space.static_body, body, (0.0, 0.0), (0.0, 0.0))
        slide.max_bias = 0.0
        slide.max_force = friction_force
        # A disc pressing evenly on the table resists spinning with 2/3 mu m g r.
        spin = pymunk.GearJoint(space.static_body, body, 0.0, 1.0)
        spin.max_bias = 0.0
        spin.max_force = friction_force * mean_radius * 2.0 / 3.0
        space.add(body, shape, slide, spin)
        return body

    # -- stepping -----------------------------------------------------------------------

    def _require_ready(self) -> None:
        if not self._ready:
            raise RuntimeError("call reset_to(state) before stepping or reading the world")

    def step(self, control_normalised: npt.ArrayLike) -> None:
        """One control step: clip and scale the control, move the arm, sub-step the physics.

        The control body moves at constant velocity along the chord between the current and
        the new joint targets; the chord stays within 0.01 cm of the joint-space arc even at
        full reach, and setting the velocity once keeps the step cheap (it is the hot loop).
        """
        self._require_ready()
        cfg = self.config
        drot, dext = _physical_control(control_normalised, cfg)
        r0, e0 = self._rotation, self._extension
        r1 = _clip(r0 + drot, cfg.rotation_limits_rad)
        e1 = _clip(e0 + dext, cfg.extension_limits_cm)

        x0, y0 = forward_kinematics(cfg, r0, e0)
        x1, y1 = forward_kinematics(cfg, r1, e1)
        control, space, dt = self._control_body, self._space, cfg.physics_dt
        period = dt * cfg.substeps
        control.position = (x0, y0)
        control.velocity = ((x1 - x0) / period, (y1 - y0) / period)
        self._substeps(space, self._space_address, dt, cfg.substeps)
        control.velocity = (0.0, 0.0)

        gx, gy = self._gripper.position
        if math.hypot(gx - x1, gy - y1) > cfg.gripper_block_tolerance_cm:
            rot, ext = inverse_kinematics(cfg, (gx, gy))
            r1 = _clip(rot, cfg.rotation_limits_rad)
            e1 = _clip(ext, cfg.extension_limits_cm)
        self._rotation, self._extension = r1, e1
        self._step += 1

    @staticmethod
    def _substeps(space: pymunk.Space, address: int, dt: float, n: int) -> None:
        """`n` physics sub-steps: `Space.step` once, then chipmunk itself (module notes)."""
        space.step(dt)
        step_space = _chipmunk.space_step
        for _ in range(n - 1):
            step_space(address, dt)

    # -- reading ------------------------------------------------------------------------

    def state(self) -> SceneState:
        """The current state (a fresh, immutable snapshot).

        Poses and twists are read from chipmunk directly (`Body.position` and friends wrap
        the same calls in a `Vec2d` each, a third of this method's cost at 4 objects); a
        test compares them with the public properties.
        """
        self._require_ready()
        position, velocity = _chipmunk.body_position, _chipmunk.body_velocity
        angle, spin = _chipmunk.body_angle, _chipmunk.body_spin
        objects = []
        for handle, vertices in self._objects:
            p, v = position(handle), velocity(handle)
            objects.append(
                ObjectState(vertices, (p.x, p.y), angle(handle), (v.x, v.y), spin(handle))
            )
        p, v = position(self._gripper_address), velocity(self._gripper_address)
        robot = RobotState(self._rotation, self._extension, (p.x, p.y), (v.x, v.y))
        return SceneState(step=self._step, robot=robot, objects=tuple(objects))

    @property
    def step_count(self) -> int:
        """Control steps taken since the episode started (carried in the state)."""
        return self._step

    @property
    def joints(self) -> tuple[float, float]:
        """(rotation rad, extension cm)."""
        return (self._rotation, self._extension)

    def gripper_position(self) -> npt.NDArray[np.float64]:
        """Where the gripper tip is, in table centimetres."""
        self._require_ready()
        return np.array(self._gripper.position, dtype=np.float64)

    def is_success(self) -> bool:
        """Whether some object is singulated now."""
        positions = [_chipmunk.body_position(handle) for handle, _ in self._objects]
        centers = [(p.x, p.y) for p in positions]
        return is_singulated_centers(centers, self.config.success_distance_cm)

    @property
    def space(self) -> pymunk.Space:
        """The live pymunk space (for benchmarks and diagnostics; do not mutate)."""
        return self._space


__all__ = ["SingulationWorld", "home_robot_state"]
