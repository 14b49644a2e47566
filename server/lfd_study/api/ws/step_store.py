"""Where the teleoperation socket keeps its steps: the study, one short unit of work a call."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy.orm import Session, sessionmaker

from lfd_study.api.ws.runtime import EpisodeEnd, EpisodeStart, InputInfo, StepRecord
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Trajectory
from lfd_study.sim.state import SceneState
from lfd_study.study import engine
from lfd_study.study import repository as repo
from lfd_study.study.errors import NotFound, WrongPhase
from lfd_study.study.world import world_config


def participant_id_for_token(session_factory: sessionmaker[Session], token: str) -> int:
    """The socket's authentication: the participant behind the link cookie."""
    with unit_of_work(session_factory) as s:
        return engine.participant_for_token(s, token).id


class StudyTeleopStore:
    """`TeleopStore` over the study: each call is one short unit of work."""

    def __init__(self, session_factory: sessionmaker[Session]) -> None:
        self.session_factory = session_factory

    def begin(self, participant_id: int, input_info: InputInfo) -> EpisodeStart:
        with unit_of_work(self.session_factory) as s:
            task = engine.get_current_task(s, participant_id)
            if task.kind != "teleop" or task.phase_index is None:
                raise WrongPhase("there is no demonstration to give now")
            info = engine.start_trajectory(s, participant_id, task.phase_index)
            traj = repo.get_trajectory(s, info.trajectory_id)
            assert traj is not None
            participant = repo.get_participant(s, participant_id)
            assert participant is not None
            study = repo.get_study(s, participant.study_id)
            assert study is not None
            config = world_config(engine.study_protocol(study).settings)
            last = None
            if info.next_t > 0:
                step = repo.step_at(s, traj.id, info.next_t - 1)
                assert step is not None
                last = (
                    step.t,
                    SceneState.from_json(step.state),
                    (step.control_rotation, step.control_extension),
                )
            return EpisodeStart(
                trajectory_id=traj.id,
                attempt=traj.attempt,
                task_kind=task.phase_kind or "",
                config=config,
                initial_state=SceneState.from_json(traj.initial_state),
                last_step=last,
            )

    def record(self, participant_id: int, trajectory_id: int, steps: Sequence[StepRecord]) -> int:
        with unit_of_work(self.session_factory) as s:
            self._own(s, participant_id, trajectory_id)
            ack = engine.record_steps(
                s,
                trajectory_id,
                [
                    engine.StepIn(
                        t=r.t,
                        state=r.state.to_json(),
                        control=r.control,
                        raw_input=r.raw_input,
                        server_time=r.server_time,
                    )
                    for r in steps
                ],
            )
            return ack.highest_t

    def finish(self, participant_id: int, trajectory_id: int, success: bool) -> EpisodeEnd:
        with unit_of_work(self.session_factory) as s:
            self._own(s, participant_id, trajectory_id)
            result = engine.finish_trajectory(s, trajectory_id, success=success)
            return EpisodeEnd(success=bool(result.success), can_redo=result.awaiting_decision)

    @staticmethod
    def _own(s: Session, participant_id: int, trajectory_id: int) -> Trajectory:
        traj = repo.get_trajectory(s, trajectory_id)
        if traj is None or traj.participant_id != participant_id:
            raise NotFound(f"trajectory {trajectory_id} does not exist")
        return traj
