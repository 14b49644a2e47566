"""Where the teleoperation socket keeps its steps: the study.

An episode's start and finish are each one short unit of work (run on the database's
interactive lane); steps go to the process's :class:`GroupCommitter`, which stores every
socket's batch in one transaction per tick.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from collections.abc import Callable, Sequence

from sqlalchemy.orm import Session, sessionmaker

from lfd_study.api.ws.group_commit import GroupCommitter
from lfd_study.api.ws.records import EpisodeEnd, EpisodeStart, InputInfo, StepRecord
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Participant, Study, TrajectoryKind
from lfd_study.sim.rollout import Policy
from lfd_study.sim.state import SceneState
from lfd_study.study import repository as repo
from lfd_study.study.enrolment import participant_for_token
from lfd_study.study.errors import WrongPhase
from lfd_study.study.interventions import finish_intervention, start_intervention
from lfd_study.study.kernel.context import get_participant, get_study
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.kernel.trajectories import owned_trajectory
from lfd_study.study.protocol_settings import Settings
from lfd_study.study.sessions import claim_live_session, require_live_session
from lfd_study.study.sim_setup import world_config
from lfd_study.study.tasks import InterventionTask, TeleopTask, get_current_task
from lfd_study.study.teleop import finish_trajectory, record_pause, start_trajectory

#: θ_k by its weights: (sha256, preset, the protocol's settings, a legacy file) → policy.
PolicyLoader = Callable[[str, str, Settings, str | None], Policy]


def _hold_participant_and_study(s: Session, participant_id: int) -> tuple[Participant, Study]:
    """The participant's and the study's rows, for the caller to hold for its unit of work.

    The session's identity map holds objects weakly: once the study layer's first lookup
    drops its reference, the next `session.get` reads the row again, and the study's row
    carries its protocol snapshot. An episode's start read each three times (6 of its 17
    statements) on the one writer thread that every session's start and commit share.
    """
    participant = get_participant(s, participant_id)
    study = get_study(s, participant.study_id)
    return participant, study


def participant_id_for_token(session_factory: sessionmaker[Session], token: str) -> int:
    """The socket's authentication: the participant behind the link cookie."""
    with unit_of_work(session_factory) as s:
        return participant_for_token(s, token).id


class StudyTeleopStore:
    """`TeleopStore` over the study: episodes one unit of work each, steps group-committed.

    Every call but `claim` first checks (`require_live_session`) that the socket still owns
    the participant's session, in the same transaction (the group commit: `lock_live_sessions`,
    once for the whole group)."""

    def __init__(
        self,
        session_factory: sessionmaker[Session],
        committer: GroupCommitter,
        policies: PolicyLoader | None = None,
    ) -> None:
        self.session_factory = session_factory
        self.committer = committer
        #: Loads θ_k for intervention rollouts (weights path, preset, settings).
        self.policies = policies

    def claim(self, participant_id: int) -> int:
        with unit_of_work(self.session_factory) as s:
            return claim_live_session(s, participant_id, {"via": "teleop_socket"}).session_id

    def begin(self, participant_id: int, session_id: int, input_info: InputInfo) -> EpisodeStart:
        with unit_of_work(self.session_factory) as s, repo.remembering(s):
            require_live_session(s, session_id)
            held = _hold_participant_and_study(s, participant_id)
            task = get_current_task(s, participant_id)
            robot: tuple[str, str | None, str, float] | None = None
            if isinstance(task, InterventionTask):
                run = start_intervention(s, participant_id, task.phase_index)
                info = run.trajectory
                robot = (run.policy_sha256, run.policy_legacy_path, run.policy_preset, run.speed)
            elif isinstance(task, TeleopTask):
                info = start_trajectory(s, participant_id, task.phase_index)
            else:
                raise WrongPhase("there is no demonstration to give now")
            settings = study_protocol(held[1]).settings
            config = world_config(settings)
            steps = repo.trajectory_steps(s, info.trajectory_id) if info.next_t > 0 else ()
            start = EpisodeStart(
                trajectory_id=info.trajectory_id,
                attempt=info.attempt,
                task_kind=task.phase_kind or "",
                config=config,
                initial_state=SceneState.from_json(info.initial_state),
                controls=tuple((st.control_rotation, st.control_extension) for st in steps),
                last_step_at=steps[-1].server_time if steps else None,
            )
        if robot is None:
            return start
        if self.policies is None:
            raise WrongPhase("this server runs no robot policies")
        sha256, legacy, preset, speed = robot  # loaded outside the transaction: it reads a file
        policy = self.policies(sha256, preset, settings, legacy)
        return dataclasses.replace(start, robot=policy, rate_hz=config.control_hz * speed)

    async def record(
        self,
        participant_id: int,
        session_id: int,
        trajectory_id: int,
        steps: Sequence[StepRecord],
        *,
        urgent: bool,
    ) -> int:
        return await self.committer.record(
            participant_id, session_id, trajectory_id, steps, urgent=urgent
        )

    def expedite(self) -> None:
        self.committer.expedite()

    def finish(
        self, participant_id: int, session_id: int, trajectory_id: int, success: bool
    ) -> EpisodeEnd:
        with unit_of_work(self.session_factory) as s:
            require_live_session(s, session_id)
            traj = owned_trajectory(s, participant_id, trajectory_id)
            if traj.kind == TrajectoryKind.HG_ROLLOUT:
                result = finish_intervention(s, trajectory_id, success=success)
            else:
                result = finish_trajectory(s, trajectory_id, success=success)
            return EpisodeEnd(success=bool(result.success), can_redo=result.awaiting_decision)

    def record_pause(
        self,
        participant_id: int,
        session_id: int,
        trajectory_id: int,
        t: int,
        paused_at: dt.datetime,
        resumed_at: dt.datetime,
    ) -> None:
        with unit_of_work(self.session_factory) as s:
            require_live_session(s, session_id)
            owned_trajectory(s, participant_id, trajectory_id)
            record_pause(s, trajectory_id, t, paused_at=paused_at, resumed_at=resumed_at)
