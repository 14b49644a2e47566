"""The participant API's service: engine calls in, API schemas out.

The engine (`lfd_study.study.engine`) owns every rule; this module only translates its
tasks, trajectories and acks into the shapes the browser renders, and runs robot rollouts
outside any transaction (a BEGIN IMMEDIATE held over a policy rollout would stall every
participant's step commits).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from lfd_study.api.participant.schemas import (
    AdvanceIn,
    ConsentIn,
    ConsentTask,
    ControlBoundsOut,
    DoneTask,
    InstructionsTask,
    JobProgressOut,
    LabelAck,
    LabelIn,
    LabelOut,
    LabelTask,
    ParticipantStateOut,
    PoseFrameOut,
    QuestionItemOut,
    QuestionnaireIn,
    QuestionnaireTask,
    ReviewTask,
    RolloutOut,
    StoppedTask,
    Task,
    TeleopDecisionIn,
    TeleopTask,
    WaitingTask,
    WatchOut,
    WatchRobotTask,
)
from lfd_study.api.scene import pose_frame, scene_spec
from lfd_study.api.services import WebServices
from lfd_study.db.engine import unit_of_work
from lfd_study.db.models import Participant, Trajectory, TrajectoryKind
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import SceneState
from lfd_study.sim.world import SingulationWorld
from lfd_study.study import engine
from lfd_study.study import repository as repo
from lfd_study.study.errors import Conflict, NotFound, WrongPhase
from lfd_study.study.protocol import LikertItem, Protocol, QuestionnairePhase
from lfd_study.study.world import world_config

TITLES = {
    "consent": "Consent",
    "instructions": "Instructions",
    "watch_robot": "Watch the trained robot",
    "practice_hc": "Practice: teleoperation",
    "practice_rc": "Practice: labelling",
    "hc_demos": "Demonstrations",
    "rc_iterations": "Label the robot's attempts",
    "questionnaire": "Questionnaire",
    "consistency_teleop": "Demonstrations",
    "consistency_relabel": "Relabel your demonstrations",
    "train_evaluate": "Training the robot",
}


def participant_for_token(session: Session, token: str) -> Participant:
    return engine.participant_for_token(session, token)


def _protocol(session: Session, participant: Participant) -> Protocol:
    study = repo.get_study(session, participant.study_id)
    if study is None:  # pragma: no cover - foreign key
        raise NotFound("study not found")
    return engine.study_protocol(study)


def _title(protocol: Protocol, phase_id: str | None, phase_kind: str | None) -> str:
    if phase_id is not None:
        title = protocol.phase_by_id(phase_id).title
        if title:
            return title
    return TITLES.get(phase_kind or "", "")


# ---------------------------------------------------------------------------------- state


def _jobs(raw: list[dict[str, Any]]) -> list[JobProgressOut]:
    out = []
    for job in raw:
        progress = job.get("progress") or {}
        epoch = progress.get("epoch")
        epochs = progress.get("max_epochs", progress.get("epochs"))
        fraction = progress.get("fraction")
        if fraction is None and isinstance(epoch, int) and isinstance(epochs, int) and epochs:
            fraction = epoch / epochs
        loss = progress.get("train_loss", progress.get("loss"))
        status = str(job.get("status", "queued"))
        out.append(
            JobProgressOut(
                status=status,
                fraction=float(fraction) if isinstance(fraction, int | float) else 0.0,
                epoch=epoch if isinstance(epoch, int) else None,
                epochs=epochs if isinstance(epochs, int) else None,
                loss=float(loss) if isinstance(loss, int | float) and math.isfinite(loss) else None,
                message=str(progress.get("stage") or progress.get("message") or status),
            )
        )
    return out


def _has_teleoperated(session: Session, participant_id: int) -> bool:
    human = (
        TrajectoryKind.PRACTICE_HC,
        TrajectoryKind.HC_DEMO,
        TrajectoryKind.CONSISTENCY_TELEOP,
    )
    return any(
        t.kind in human and t.status.value == "complete"
        for t in repo.participant_trajectories(session, participant_id)
    )


def state(services: WebServices, session: Session, participant: Participant) -> ParticipantStateOut:
    task = engine.get_current_task(session, participant.id)
    protocol = _protocol(session, participant)
    n_phases = _n_phases(protocol)
    return ParticipantStateOut(
        code=participant.code,
        phase_index=participant.phase_index,
        n_phases=n_phases,
        task=_task(session, participant, protocol, task),
    )


def _n_phases(protocol: Protocol) -> int:
    return len(protocol.plan(protocol.block_ids))


def _task(session: Session, participant: Participant, protocol: Protocol, task: Any) -> Task:
    d: dict[str, Any] = task.data
    common = {
        "phase_index": task.phase_index if task.phase_index is not None else -1,
        "phase_id": task.phase_id or "",
        "title": _title(protocol, task.phase_id, task.phase_kind),
    }
    settings = protocol.settings
    kind = task.kind
    if kind == "consent":
        return ConsentTask(**common, version=d["version"], text=d["text"])
    if kind == "instructions":
        return InstructionsTask(**common, text=d["text"])
    if kind == "watch_robot":
        return WatchRobotTask(**common, n=int(d.get("n", 1)))
    if kind == "teleop":
        info = d.get("trajectory")
        attempt = info.attempt if info is not None else _next_attempt(session, participant, task)
        return TeleopTask(
            **common,
            phase_kind=task.phase_kind or "",
            slot=info.slot if info is not None else int(d.get("slot", 0)),
            n=int(d["n"]),
            done=int(d["done"]),
            attempt=attempt,
            max_attempts=settings.max_hc_attempts if task.phase_kind == "hc_demos" else 1,
            allow_redo=settings.allow_hc_redo and task.phase_kind == "hc_demos",
            rate_hz=settings.control_hz,
            horizon=settings.horizon,
            needs_device_check=not _has_teleoperated(session, participant.id),
            resume_t=info.next_t if info is not None and info.next_t > 0 else None,
        )
    if kind == "review":
        return ReviewTask(
            **common,
            phase_kind=task.phase_kind or "",
            trajectory_id=int(d["trajectory_id"]),
            success=bool(d.get("success")),
            can_redo=bool(d.get("can_redo")),
            n=int(d["n"]),
            done=int(d["done"]),
        )
    if kind == "label":
        return LabelTask(
            **common,
            phase_kind=task.phase_kind or "",
            n=int(d["n"]),
            done=int(d["done"]),
            iteration=d.get("iteration"),
        )
    if kind == "questionnaire":
        phase = protocol.phase_by_id(task.phase_id or "")
        anchors = _anchors(phase)
        return QuestionnaireTask(
            **common,
            questionnaire=d["questionnaire"],
            items=[
                QuestionItemOut(
                    id=i["id"],
                    text=i["text"],
                    type=i["type"],
                    min=i["min"],
                    max=i["max"],
                    step=i["step"],
                    required=i["required"],
                    max_length=int(i.get("max_length", 2000)),
                    anchors=anchors.get(i["id"]),
                )
                for i in d["items"]
            ],
        )
    if kind == "wait_training":
        return WaitingTask(
            **common,
            reason="The robot is learning from your demonstrations.",
            jobs=_jobs(list(d.get("jobs", []))),
        )
    if kind in ("paused", "withdrawn"):
        text = (
            "Your session is paused by the experimenter. Please wait or ask them."
            if kind == "paused"
            else "Your participation has ended. Thank you."
        )
        return StoppedTask(**common, text=text)
    return DoneTask(
        phase_index=-1,
        phase_id="",
        title="Thank you",
        text="You have completed the study. Thank you for your time!",
    )


def _anchors(phase: Any) -> dict[str, tuple[str, str]]:
    if not isinstance(phase, QuestionnairePhase):
        return {}
    out: dict[str, tuple[str, str]] = {}
    for item in phase.items:
        if isinstance(item, LikertItem) and item.anchors is not None:
            out[item.id] = item.anchors
    tlx = ("very low", "very high")
    out.update({i.id: tlx for i in phase.scale_items() if i.type == "tlx"})
    out["tlx_performance"] = ("perfect", "failure")
    return out


def _next_attempt(session: Session, participant: Participant, task: Any) -> int:
    slot = int(task.data.get("slot", 0))
    return sum(
        1
        for t in repo.phase_trajectories(session, participant.id, task.phase_index)
        if t.slot == slot
    )


# ---------------------------------------------------------------------------------- writes


def consent(
    services: WebServices, session: Session, participant: Participant, body: ConsentIn
) -> None:
    if not body.agree:
        raise Conflict("consent is needed to take part; close the page to leave", 422)
    engine.give_consent(session, participant.id, body.phase_index, body.version)


def advance(
    services: WebServices, session: Session, participant: Participant, body: AdvanceIn
) -> None:
    engine.complete_phase(session, participant.id, body.phase_index)


def questionnaire(
    services: WebServices, session: Session, participant: Participant, body: QuestionnaireIn
) -> None:
    answers: dict[str, Any] = {}
    for a in body.answers:
        if a.item_id in answers:
            raise Conflict(f"item {a.item_id!r} answered twice", 422)
        answers[a.item_id] = a.text if a.text is not None else a.value
    engine.answer_questionnaire(session, participant.id, body.phase_index, answers)


def _own_trajectory(session: Session, participant: Participant, trajectory_id: int) -> Trajectory:
    traj = repo.get_trajectory(session, trajectory_id)
    # Another participant's trajectory reads exactly like a missing one: ids leak nothing.
    if traj is None or traj.participant_id != participant.id:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    return traj


def teleop_decision(
    services: WebServices, session: Session, participant: Participant, body: TeleopDecisionIn
) -> None:
    traj = _own_trajectory(session, participant, body.trajectory_id)
    if traj.phase_index != body.phase_index:
        raise WrongPhase("that demonstration belongs to another phase")
    engine.decide_trajectory(session, traj.id, redo=body.redo)


# ---------------------------------------------------------------------------------- rollouts


def _frames(
    config: WorldConfig, states: list[SceneState], controls: list[tuple[float, float]]
) -> list[PoseFrameOut]:
    """One frame per stored step, plus the state the last control led to (for the eye)."""
    frames = [pose_frame(s, config) for s in states]
    if states:
        world = SingulationWorld(config)
        world.reset_to(states[-1])
        world.step(np.array(controls[-1]))
        frames.append(pose_frame(world.state(), config))
    return frames


def _rollout_out(session: Session, protocol: Protocol, traj: Trajectory) -> RolloutOut:
    config = world_config(protocol.settings)
    steps = list(repo.trajectory_steps(session, traj.id))
    states = [SceneState.from_json(s.state) for s in steps]
    controls = [(s.control_rotation, s.control_extension) for s in steps]
    latest = repo.latest_labels(session, traj.id)
    needed = math.ceil(protocol.settings.labelling.min_fraction * len(steps) - 1e-9)
    initial = states[0] if states else SceneState.from_json(traj.initial_state)
    return RolloutOut(
        trajectory_id=traj.id,
        phase_index=traj.phase_index,
        kind=traj.kind.value,
        scene=scene_spec(config, initial),
        frames=_frames(config, states, controls),
        executed=controls,
        labels=[
            LabelOut(t=t, rotation=lab.rotation, extension=lab.extension, revision=lab.revision)
            for t, lab in sorted(latest.items())
        ],
        rate_hz=protocol.settings.control_hz,
        playback_speed=protocol.settings.playback_speed,
        required_steps=needed,
        bounds=ControlBoundsOut(
            rotation_deg=protocol.settings.control_bounds.rotation_deg,
            extension_cm=protocol.settings.control_bounds.extension_cm,
        ),
        show_executed=traj.kind != TrajectoryKind.CONSISTENCY_RELABEL,
    )


def _ensure_robot_rollout(services: WebServices, participant_id: int, phase_index: int) -> int:
    """Plan (read), run (no transaction), store (write): three short units of work."""
    with unit_of_work(services.session_factory) as s:
        plan = engine.plan_robot_rollout(s, participant_id, phase_index)
    if plan.existing_trajectory_id is not None:
        return plan.existing_trajectory_id
    result = engine.execute_rollout(plan, services.runtime)
    with unit_of_work(services.session_factory) as s:
        info = engine.store_robot_rollout(s, plan, result)
    return info.trajectory_id


def rollout(services: WebServices, session: Session, participant: Participant) -> RolloutOut:
    """The rollout to label now; made (and stored) on first request."""
    task = engine.get_current_task(session, participant.id)
    if task.kind != "label" or task.phase_index is None:
        raise WrongPhase("there is nothing to label now")
    info = task.data.get("trajectory")
    if info is not None:
        trajectory_id = info.trajectory_id
    elif task.phase_kind == "consistency_relabel":
        trajectory_id = engine.start_relabel(
            session, participant.id, task.phase_index
        ).trajectory_id
    else:
        # Leave the request's transaction before the (slow) rollout; see module docstring.
        session.commit()
        trajectory_id = _ensure_robot_rollout(services, participant.id, task.phase_index)
    traj = _own_trajectory(session, participant, trajectory_id)
    return _rollout_out(session, _protocol(session, participant), traj)


def watch(services: WebServices, session: Session, participant: Participant) -> WatchOut:
    task = engine.get_current_task(session, participant.id)
    if task.kind != "watch_robot" or task.phase_index is None:
        raise WrongPhase("there is no robot to watch now")
    ids = list(task.data.get("trajectory_ids", []))
    if task.data.get("needs_rollout"):
        session.commit()
        ids.append(_ensure_robot_rollout(services, participant.id, task.phase_index))
    traj = _own_trajectory(session, participant, ids[-1])
    protocol = _protocol(session, participant)
    out = _rollout_out(session, protocol, traj)
    return WatchOut(
        phase_index=traj.phase_index,
        scene=out.scene,
        frames=out.frames,
        rate_hz=protocol.settings.control_hz,
        success=bool(traj.success),
    )


def label(
    services: WebServices,
    session: Session,
    participant: Participant,
    trajectory_id: int,
    t: int,
    body: LabelIn,
) -> LabelAck:
    traj = _own_trajectory(session, participant, trajectory_id)
    ack = engine.record_label(
        session,
        traj.id,
        t,
        body.rotation,
        body.extension,
        revision=body.revision,
        client_time=body.client_time,
    )
    protocol = _protocol(session, participant)
    total = repo.step_count(session, traj.id)
    return LabelAck(
        trajectory_id=traj.id,
        t=ack.t,
        revision=ack.revision,
        duplicate=ack.duplicate,
        labelled_steps=repo.labelled_step_count(session, traj.id),
        total_steps=total,
        required_steps=math.ceil(protocol.settings.labelling.min_fraction * total - 1e-9),
    )


def finish_labelling(
    services: WebServices, session: Session, participant: Participant, trajectory_id: int
) -> None:
    traj = _own_trajectory(session, participant, trajectory_id)
    engine.finish_labelling(session, traj.id)
