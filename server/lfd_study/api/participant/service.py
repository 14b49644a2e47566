"""The participant API's service: study calls in, API schemas out.

The study (`lfd_study.study`) owns every rule; this module maps each typed task, rollout
and ack one to one onto the shape the browser renders, and runs robot rollouts outside any
transaction (a BEGIN IMMEDIATE held over a policy rollout would stall every participant's
step commits).
"""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from lfd_study.api.participant.schemas import (
    AdvanceIn,
    CompletionOut,
    ConsentIn,
    ConsentTask,
    ControlBoundsOut,
    DeviceCheckOut,
    DoneTask,
    InstructionsTask,
    InterventionTask,
    JobProgressOut,
    LabelAck,
    LabelIn,
    LabellingReplayOut,
    LabelOut,
    LabelTask,
    ParticipantStateOut,
    PoseFrameOut,
    QuestionItemOut,
    QuestionnaireIn,
    QuestionnaireTask,
    QuizQuestionOut,
    QuizTask,
    ReviewTask,
    StoppedTask,
    Task,
    TeleopDecisionIn,
    TeleopPreviewOut,
    TeleopTask,
    WaitingTask,
    WatchOut,
    WatchRobotTask,
)
from lfd_study.api.scene import pose_frame, scene_spec
from lfd_study.api.services import AppServices
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Participant
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.rollout import replay
from lfd_study.sim.state import SceneState
from lfd_study.study import labelling, tasks
from lfd_study.study import repository as repo
from lfd_study.study.completion import Completion, completion_of
from lfd_study.study.consent import give_consent
from lfd_study.study.errors import Conflict, WrongPhase
from lfd_study.study.kernel.plans import study_protocol
from lfd_study.study.kernel.trajectories import owned_trajectory
from lfd_study.study.labelling import ReplayView, record_label, rollout_view, start_relabel
from lfd_study.study.progress import complete_phase
from lfd_study.study.questionnaires import answer_questionnaire
from lfd_study.study.rollouts import execute_rollout, plan_robot_rollout, store_robot_rollout
from lfd_study.study.sim_setup import world_config
from lfd_study.study.teleop import decide_trajectory, preview_state

#: Titles of phases whose protocol entry gives none.
TITLES = {
    "consent": "Consent",
    "instructions": "Instructions",
    "watch_robot": "Watch the trained robot",
    "practice_hc": "Practice: teleoperation",
    "practice_rc": "Practice: labelling",
    "hc_demos": "Demonstrations",
    "rc_iterations": "Label the robot's attempts",
    "hg_iterations": "Step in when the robot goes wrong",
    "questionnaire": "Questionnaire",
    "consistency_teleop": "Demonstrations",
    "consistency_relabel": "Relabel your demonstrations",
    "train_evaluate": "Training the robot",
    "quiz": "Check your understanding",
}
WAITING_REASON = "The robot is learning from your demonstrations."
WAITING_FAILED_REASON = (
    "Something went wrong while the robot was learning. The experimenter has been told "
    "and will restart it; please keep this page open: it moves on by itself once the "
    "robot has learned."
)
STOPPED_TEXT = {
    "paused": "Your session is paused by the experimenter. Please wait or ask them.",
    "withdrawn": "Your participation has ended. Thank you.",
    "screened_out": "Thank you for your time. This study is not a fit this time, so it ends here.",
}
DONE_TEXT = "You have completed the study. Thank you for your time!"


# ---------------------------------------------------------------------------------- state


def state(services: AppServices, session: Session, participant: Participant) -> ParticipantStateOut:
    view = tasks.participant_state(session, participant.id)
    task = task_out(view.task)
    if isinstance(task, DoneTask | StoppedTask):
        ending = completion_of(session, participant.id)
        if ending is not None:
            task = task.model_copy(update={"completion": completion_out(ending)})
    return ParticipantStateOut(
        code=view.code,
        phase_index=view.phase_index,
        n_phases=view.n_phases,
        task=task,
    )


def completion_out(c: Completion) -> CompletionOut:
    return CompletionOut(
        ending=c.ending,
        code=c.code,
        redirect_url=c.redirect_url,
        redirect_delay_s=c.redirect_delay_s,
        redirect_problem=c.redirect_problem,
    )


def _where(task: tasks.TaskBase) -> dict[str, Any]:
    return {
        "phase_index": task.phase_index,
        "phase_id": task.phase_id,
        "title": task.title or TITLES.get(task.phase_kind, ""),
    }


def _job_out(job: tasks.JobProgress) -> JobProgressOut:
    return JobProgressOut(
        status=job.status,
        fraction=job.fraction,
        epoch=job.epoch,
        epochs=job.epochs,
        loss=job.loss,
        message=job.message,
    )


def task_out(task: tasks.Task) -> Task:
    """The schema of each task kind, field for field."""
    match task:
        case tasks.ConsentTask():
            return ConsentTask(**_where(task), version=task.version, text=task.text)
        case tasks.InstructionsTask():
            return InstructionsTask(**_where(task), text=task.text)
        case tasks.WatchRobotTask():
            return WatchRobotTask(**_where(task), n=task.n)
        case tasks.TeleopTask():
            return TeleopTask(
                **_where(task),
                phase_kind=task.phase_kind,
                slot=task.slot,
                n=task.n,
                done=task.done,
                attempt=task.attempt,
                max_attempts=task.max_attempts,
                allow_redo=task.allow_redo,
                rate_hz=task.rate_hz,
                horizon=task.horizon,
                needs_device_check=task.needs_device_check,
                resume_t=task.resume_t,
                device_check=DeviceCheckOut(**task.device_check.model_dump()),
            )
        case tasks.ReviewTask():
            return ReviewTask(
                **_where(task),
                phase_kind=task.phase_kind,
                trajectory_id=task.trajectory_id,
                success=task.success,
                can_redo=task.can_redo,
                n=task.n,
                done=task.done,
            )
        case tasks.LabelTask():
            return LabelTask(
                **_where(task),
                phase_kind=task.phase_kind,
                n=task.n,
                done=task.done,
                iteration=task.iteration,
            )
        case tasks.InterventionTask():
            resume = task.trajectory.next_t if task.trajectory is not None else 0
            return InterventionTask(
                **_where(task),
                n=task.n,
                done=task.done,
                iteration=task.iteration,
                rate_hz=task.rate_hz,
                speed=task.speed,
                horizon=task.horizon,
                resume_t=resume if resume > 0 else None,
            )
        case tasks.QuestionnaireTask():
            return QuestionnaireTask(
                **_where(task),
                questionnaire=task.questionnaire,
                items=[
                    QuestionItemOut(
                        id=i.id,
                        text=i.text,
                        type=i.type,
                        min=i.min,
                        max=i.max,
                        step=i.step,
                        required=i.required,
                        max_length=i.max_length,
                        anchors=i.anchors,
                    )
                    for i in task.items
                ],
            )
        case tasks.WaitingTask():
            return WaitingTask(
                **_where(task),
                reason=WAITING_FAILED_REASON if task.job_failed else WAITING_REASON,
                jobs=[_job_out(j) for j in task.jobs],
                job_failed=task.job_failed,
            )
        case tasks.QuizTask():
            return QuizTask(
                **_where(task),
                questions=[
                    QuizQuestionOut(id=q.id, text=q.text, options=list(q.options))
                    for q in task.questions
                ],
                attempt=task.attempt,
                max_attempts=task.max_attempts,
                wrong=list(task.wrong),
            )
        case tasks.StoppedTask():
            return StoppedTask(**_where(task), reason=task.reason, text=STOPPED_TEXT[task.reason])
        case tasks.DoneTask():
            return DoneTask(phase_index=-1, phase_id="", title="Thank you", text=DONE_TEXT)


# ---------------------------------------------------------------------------------- writes


def consent(
    services: AppServices, session: Session, participant: Participant, body: ConsentIn
) -> None:
    if not body.agree:
        raise Conflict("consent is needed to take part; close the page to leave", 422)
    give_consent(session, participant.id, body.phase_index, body.version)


def advance(
    services: AppServices, session: Session, participant: Participant, body: AdvanceIn
) -> None:
    complete_phase(session, participant.id, body.phase_index)


def questionnaire(
    services: AppServices, session: Session, participant: Participant, body: QuestionnaireIn
) -> None:
    answers: dict[str, Any] = {}
    for a in body.answers:
        if a.item_id in answers:
            raise Conflict(f"item {a.item_id!r} answered twice", 422)
        answers[a.item_id] = a.text if a.text is not None else a.value
    answer_questionnaire(session, participant.id, body.phase_index, answers)


def teleop_decision(
    services: AppServices, session: Session, participant: Participant, body: TeleopDecisionIn
) -> None:
    traj = owned_trajectory(session, participant.id, body.trajectory_id)
    if traj.phase_index != body.phase_index:
        raise WrongPhase("that demonstration belongs to another phase")
    decide_trajectory(session, traj.id, redo=body.redo)


# ---------------------------------------------------------------------------------- rollouts


def _frames(
    config: WorldConfig, states: tuple[SceneState, ...], controls: tuple[tuple[float, float], ...]
) -> list[PoseFrameOut]:
    """One frame per stored step, plus the state the last control led to (for the eye)."""
    frames = [pose_frame(s, config) for s in states]
    if states:
        frames.append(pose_frame(replay(config, states[-1], controls[-1:]).final_state, config))
    return frames


def _rollout_out(view: ReplayView) -> LabellingReplayOut:
    settings = view.settings
    config = world_config(settings)
    return LabellingReplayOut(
        trajectory_id=view.trajectory_id,
        phase_index=view.phase_index,
        kind=view.kind,
        scene=scene_spec(config, view.initial_state),
        frames=_frames(config, view.states, view.controls),
        executed=list(view.controls),
        labels=[
            LabelOut(t=lab.t, rotation=lab.rotation, extension=lab.extension, revision=lab.revision)
            for lab in view.labels
        ],
        rate_hz=settings.control_hz,
        playback_speed=settings.playback_speed,
        required_steps=view.required_steps,
        bounds=ControlBoundsOut(
            rotation_deg=settings.control_bounds.rotation_deg,
            extension_cm=settings.control_bounds.extension_cm,
        ),
        show_executed=view.show_executed,
    )


def _ensure_robot_rollout(services: AppServices, participant_id: int, phase_index: int) -> int:
    """Plan (read), run (no transaction), store (write): three short units of work."""
    with unit_of_work(services.session_factory) as s:
        plan = plan_robot_rollout(s, participant_id, phase_index)
    if plan.existing_trajectory_id is not None:
        return plan.existing_trajectory_id
    result = execute_rollout(plan, services.runtime)
    with unit_of_work(services.session_factory) as s:
        info = store_robot_rollout(s, plan, result)
    return info.trajectory_id


def rollout(
    services: AppServices, session: Session, participant: Participant
) -> LabellingReplayOut:
    """The rollout to label now; made (and stored) on first request."""
    task = tasks.get_current_task(session, participant.id)
    if not isinstance(task, tasks.LabelTask):
        raise WrongPhase("there is nothing to label now")
    if task.trajectory is not None:
        trajectory_id = task.trajectory.trajectory_id
    elif task.phase_kind == "consistency_relabel":
        trajectory_id = start_relabel(session, participant.id, task.phase_index).trajectory_id
    else:
        # Leave the request's transaction before the (slow) rollout; see module docstring.
        session.commit()
        trajectory_id = _ensure_robot_rollout(services, participant.id, task.phase_index)
    return _rollout_out(rollout_view(session, participant.id, trajectory_id))


def watch(services: AppServices, session: Session, participant: Participant) -> WatchOut:
    task = tasks.get_current_task(session, participant.id)
    if not isinstance(task, tasks.WatchRobotTask):
        raise WrongPhase("there is no robot to watch now")
    ids = list(task.trajectory_ids)
    if task.needs_rollout:
        session.commit()
        ids.append(_ensure_robot_rollout(services, participant.id, task.phase_index))
    out = _rollout_out(view := rollout_view(session, participant.id, ids[-1]))
    return WatchOut(
        phase_index=view.phase_index,
        scene=out.scene,
        frames=out.frames,
        rate_hz=view.settings.control_hz,
        success=bool(view.success),
    )


def teleop_preview(session: Session, participant: Participant) -> TeleopPreviewOut:
    """The next demonstration's pile, drawn as the episode will start (before Begin)."""
    task = tasks.get_current_task(session, participant.id)
    if not isinstance(task, tasks.TeleopTask):
        raise WrongPhase("there is no demonstration to give now")
    state = SceneState.from_json(preview_state(session, participant.id, task.phase_index))
    study = repo.get_study(session, participant.study_id)
    assert study is not None
    config = world_config(study_protocol(study).settings)
    return TeleopPreviewOut(
        phase_index=task.phase_index,
        scene=scene_spec(config, state),
        frame=pose_frame(state, config),
    )


def label(
    services: AppServices,
    session: Session,
    participant: Participant,
    trajectory_id: int,
    t: int,
    body: LabelIn,
) -> LabelAck:
    traj = owned_trajectory(session, participant.id, trajectory_id)
    ack = record_label(
        session,
        traj.id,
        t,
        body.rotation,
        body.extension,
        revision=body.revision,
        client_time=body.client_time,
        frame_delay_ms=body.frame_delay_ms,
    )
    return LabelAck(
        trajectory_id=ack.trajectory_id,
        t=ack.t,
        revision=ack.revision,
        duplicate=ack.duplicate,
        labelled_steps=ack.labelled_steps,
        total_steps=ack.total_steps,
        required_steps=ack.required_steps,
    )


def finish_labelling(
    services: AppServices, session: Session, participant: Participant, trajectory_id: int
) -> None:
    traj = owned_trajectory(session, participant.id, trajectory_id)
    labelling.finish_labelling(session, traj.id)
