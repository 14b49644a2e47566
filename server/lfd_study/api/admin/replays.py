"""The dashboard's trajectory player: a stored trajectory's frames, and a participant's
live steps as they are committed (polled; it never touches the participant's socket)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy.orm import Session

from lfd_study.api.admin import repository as repo
from lfd_study.api.admin.schemas import LiveOut, ReplayFrameOut, ReplayOut
from lfd_study.api.admin.service import participant_and_study
from lfd_study.api.scene import pose_frame, scene_spec
from lfd_study.db.models import Step
from lfd_study.sim.state import SceneState
from lfd_study.study import repository as study_repo
from lfd_study.study.errors import NotFound
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.sim_setup import world_config

MAX_LIVE_FRAMES = 300
MAX_REPLAY_STEPS = 5000


def _frames(
    steps: Sequence[Step], config: Any, labels: dict[int, tuple[float, float]]
) -> list[ReplayFrameOut]:
    frames = []
    for st in steps:
        state = SceneState.from_json(st.state)
        pose = pose_frame(state, config)
        frames.append(
            ReplayFrameOut(
                t=st.t,
                arm=pose.arm,
                bodies=pose.bodies,
                success=pose.success,
                u=(st.control_rotation, st.control_extension),
                driver=st.driver.value,
                label=labels.get(st.t),
            )
        )
    return frames


def replay(session: Session, trajectory_id: int) -> ReplayOut:
    traj = study_repo.get_trajectory(session, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    _, study = participant_and_study(session, traj.participant_id)
    settings = study_protocol(study).settings
    config = world_config(settings)
    steps = study_repo.trajectory_steps(session, traj.id)[:MAX_REPLAY_STEPS]
    labels = {
        t: (lab.rotation, lab.extension)
        for t, lab in study_repo.latest_labels(session, traj.id).items()
    }
    initial = SceneState.from_json(traj.initial_state)
    return ReplayOut(
        trajectory_id=traj.id,
        participant_id=traj.participant_id,
        kind=traj.kind.value,
        status=traj.status.value,
        success=traj.success,
        control_hz=settings.control_hz,
        scene=scene_spec(config, initial),
        frames=_frames(steps, config, labels),
    )


def live(session: Session, participant_id: int, trajectory_id: int | None, after_t: int) -> LiveOut:
    """New committed steps of the participant's open (else latest) trajectory since `after_t`.

    Polled by the dashboard: it sees what is durable, a fraction of a second behind the
    participant (steps are committed in ~200 ms batches), and never touches their socket.
    """
    p, study = participant_and_study(session, participant_id)
    traj = repo.recording_trajectory(session, p.id) or repo.latest_trajectory(session, p.id)
    if traj is None:
        return LiveOut(
            participant_id=p.id,
            trajectory_id=None,
            kind=None,
            status=None,
            scene=None,
            frames=[],
            next_t=0,
        )
    config = world_config(study_protocol(study).settings)
    if traj.id != trajectory_id:
        after_t = -1  # a new episode: send its shapes and its steps from the start
    steps = repo.steps_after(session, traj.id, after_t, MAX_LIVE_FRAMES)
    if traj.id != trajectory_id:
        # Start close to now rather than replaying a long episode from its first step.
        newest = study_repo.max_step_t(session, traj.id)
        if newest is not None and newest >= MAX_LIVE_FRAMES:
            steps = repo.steps_after(session, traj.id, newest - 30, MAX_LIVE_FRAMES)
    return LiveOut(
        participant_id=p.id,
        trajectory_id=traj.id,
        kind=traj.kind.value,
        status=traj.status.value,
        scene=scene_spec(config, SceneState.from_json(traj.initial_state))
        if traj.id != trajectory_id
        else None,
        frames=_frames(steps, config, {}),
        next_t=steps[-1].t if steps else after_t,
    )
