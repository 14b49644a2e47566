"""What the canvas needs from a `SceneState`: static shapes once, compact poses per step.

Colours and proportions are the server's colour render's own (`sim.render`), so that the
browser's picture and a stored PNG of the same state look alike.
"""

from __future__ import annotations

from lfd_study.api.participant.schemas import PoseFrameOut, SceneSpecOut, ShapeOut
from lfd_study.api.ws.protocol import Frame
from lfd_study.sim import render
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import SceneState
from lfd_study.sim.success import is_singulated

#: `render_color` draws the link 2 cm wide and the base as a 3 cm disc.
ARM_WIDTH_CM = 2.0
BASE_RADIUS_CM = 3.0


def _hex(rgb: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def scene_spec(config: WorldConfig, state: SceneState) -> SceneSpecOut:
    size = config.table_size_cm
    return SceneSpecOut(
        bounds=(0.0, 0.0, size, size),
        arm_base=config.base_position_cm,
        base_radius=BASE_RADIUS_CM,
        arm_width=ARM_WIDTH_CM,
        gripper_radius=config.gripper_radius_cm,
        success_distance=config.success_distance_cm,
        table_color=_hex(render.TABLE_RGB),
        object_color=_hex(render.OBJECT_RGB),
        object_edge_color=_hex(render.OBJECT_EDGE_RGB),
        arm_color=_hex(render.ARM_RGB),
        gripper_color=_hex(render.GRIPPER_RGB),
        success_color=_hex(render.SUCCESS_RGB),
        bodies=[ShapeOut(vertices=list(o.vertices)) for o in state.objects],
    )


def arm_pose(state: SceneState) -> tuple[float, float, float, float]:
    r = state.robot
    return (r.rotation, r.extension, r.gripper_position[0], r.gripper_position[1])


def body_poses(state: SceneState) -> tuple[tuple[float, float, float], ...]:
    return tuple((o.position[0], o.position[1], o.angle) for o in state.objects)


def pose_frame(state: SceneState, config: WorldConfig) -> PoseFrameOut:
    return PoseFrameOut(
        t=state.step,
        arm=arm_pose(state),
        bodies=list(body_poses(state)),
        success=is_singulated(state, config),
    )


def binary_frame(
    state: SceneState,
    *,
    episode: int,
    t: int,
    done: bool,
    success: bool,
    server_us: int,
    u: tuple[float, float],
    human: bool = False,
) -> Frame:
    return Frame(
        episode=episode,
        t=t,
        done=done,
        success=success,
        server_us=server_us,
        u=u,
        arm=arm_pose(state),
        bodies=body_poses(state),
        human=human,
    )
