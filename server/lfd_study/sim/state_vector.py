"""The scene state as one flat float vector, in one documented order.

The Gymnasium env's ``state`` observation and the LeRobot export's ``observation.state``
are this vector, so a policy trained on one reads the other: the arm's joints, the
gripper tip, then each object's pose. Velocities are left out (the paper's policies see
poses, and the exact state stays available as JSON where replays need it).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from lfd_study.sim.state import SceneState

ROBOT_FEATURES = ("robot_rotation", "robot_extension", "gripper_x", "gripper_y")
OBJECT_FEATURES = ("x", "y", "angle")


def state_feature_names(n_objects: int) -> list[str]:
    """Names of the vector's entries: rad for rotation and angles, cm for the rest."""
    objects = [f"object_{i}_{q}" for i in range(n_objects) for q in OBJECT_FEATURES]
    return [*ROBOT_FEATURES, *objects]


def state_vector(state: SceneState) -> npt.NDArray[np.float32]:
    """`state` in :func:`state_feature_names` order, as float32."""
    robot = state.robot
    values = [robot.rotation, robot.extension, *robot.gripper_position]
    for obj in state.objects:
        values += [obj.position[0], obj.position[1], obj.angle]
    return np.asarray(values, dtype=np.float32)
