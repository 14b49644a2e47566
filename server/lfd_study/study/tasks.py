"""The task ladder: what the participant should be shown now, as one typed task.

:func:`get_current_task` returns one of the frozen dataclasses of :data:`Task`, one per
thing a participant can be asked to do. Their ``kind`` names are the one vocabulary of
tasks: the participant API's schemas carry the same names (``tests/api`` checks it), the
browser renders them, and the synthetic participants match on the classes. Every rule a
screen depends on (may the demo be redone, how many attempts, is the device check due)
is decided here, so the API only translates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Literal, TypedDict

from sqlalchemy.orm import Session

from lfd_study.db.models import Job, ParticipantStatus, TrajectoryStatus
from lfd_study.study import repository as repo
from lfd_study.study.kernel.context import (
    HUMAN_DRIVEN,
    TELEOP_PHASES,
    ParticipantContext,
    context_of,
    get_participant,
)
from lfd_study.study.kernel.slots import filled_slots, iteration_policy_size, next_slot, slot_count
from lfd_study.study.kernel.trajectories import TrajectoryInfo, pending_review, trajectory_info
from lfd_study.study.progress import advance, ensure_final_trainings, final_evaluations_done
from lfd_study.study.protocol import (
    ConsentPhase,
    HcDemosPhase,
    HgIterationsPhase,
    InstructionsPhase,
    PlannedPhase,
    QuestionnairePhase,
    RcIterationsPhase,
    TrainEvaluatePhase,
    WatchRobotPhase,
)
from lfd_study.study.protocol_items import ScaleItem
from lfd_study.study.protocol_remote import DeviceCheckSpec, QuizPhase
from lfd_study.study.training.requests import request_training


@dataclass(frozen=True)
class TaskBase:
    """Where the task belongs: the phase (index -1 and empty ids once there is none)."""

    participant_id: int
    phase_index: int
    phase_id: str
    phase_kind: str
    block_id: str | None
    #: The protocol's title of the phase, if it gives one.
    title: str | None


@dataclass(frozen=True)
class ConsentTask(TaskBase):
    kind: ClassVar[Literal["consent"]] = "consent"
    version: str
    text: str


@dataclass(frozen=True)
class InstructionsTask(TaskBase):
    kind: ClassVar[Literal["instructions"]] = "instructions"
    text: str


@dataclass(frozen=True)
class WatchRobotTask(TaskBase):
    """Watch the robot; `needs_rollout` while fewer than `n` rollouts have been made."""

    kind: ClassVar[Literal["watch_robot"]] = "watch_robot"
    n: int
    done: int
    trajectory_ids: tuple[int, ...]
    needs_rollout: bool


@dataclass(frozen=True)
class TeleopTask(TaskBase):
    """Teleoperate slot `slot`; `trajectory` is the open attempt to resume, if any."""

    kind: ClassVar[Literal["teleop"]] = "teleop"
    n: int
    done: int
    slot: int
    attempt: int
    max_attempts: int
    allow_redo: bool
    rate_hz: float
    horizon: int
    #: The device check is shown until the participant has finished one teleoperation.
    needs_device_check: bool
    #: The thresholds the device check holds the browser to (protocol settings).
    device_check: DeviceCheckSpec
    trajectory: TrajectoryInfo | None

    @property
    def resume_t(self) -> int | None:
        """The step to resume an interrupted episode at (None for a fresh start)."""
        t = self.trajectory.next_t if self.trajectory is not None else 0
        return t if t > 0 else None


@dataclass(frozen=True)
class ReviewTask(TaskBase):
    """A demonstration ended without success: redo it or keep it."""

    kind: ClassVar[Literal["review"]] = "review"
    n: int
    done: int
    trajectory_id: int
    success: bool
    can_redo: bool


@dataclass(frozen=True)
class LabelTask(TaskBase):
    """Label a rollout; `trajectory` is None until it is made (or copied, for a relabel)."""

    kind: ClassVar[Literal["label"]] = "label"
    n: int
    done: int
    iteration: int | None
    trajectory: TrajectoryInfo | None


@dataclass(frozen=True)
class InterventionTask(TaskBase):
    """Watch θ_`iteration` drive and take over where it goes wrong (hg_iterations).

    `trajectory` is the open rollout to resume, if any; the robot streams at
    `rate_hz` · `speed` steps per second.
    """

    kind: ClassVar[Literal["intervene"]] = "intervene"
    n: int
    done: int
    iteration: int
    rate_hz: float
    speed: float
    horizon: int
    trajectory: TrajectoryInfo | None


@dataclass(frozen=True)
class QuestionnaireTask(TaskBase):
    kind: ClassVar[Literal["questionnaire"]] = "questionnaire"
    questionnaire: str
    items: tuple[ScaleItem, ...]


@dataclass(frozen=True)
class QuizQuestionView:
    """A quiz question as shown: the options, never which one is right."""

    id: str
    text: str
    options: tuple[str, ...]


@dataclass(frozen=True)
class QuizTask(TaskBase):
    """The comprehension quiz; `wrong` names the questions the last attempt got wrong."""

    kind: ClassVar[Literal["quiz"]] = "quiz"
    questions: tuple[QuizQuestionView, ...]
    attempt: int
    max_attempts: int
    wrong: tuple[str, ...]


@dataclass(frozen=True)
class JobProgress:
    """A training or evaluation job as a waiting participant sees it."""

    status: str
    fraction: float
    epoch: int | None
    epochs: int | None
    loss: float | None
    message: str


@dataclass(frozen=True)
class WaitingTask(TaskBase):
    """The policy the next step needs is being trained (or evaluated)."""

    kind: ClassVar[Literal["waiting"]] = "waiting"
    iteration: int | None
    jobs: tuple[JobProgress, ...]
    #: A job of theirs failed for good: the dashboard shows it to the experimenter with a
    #: Retry button (and the worker logged it); the flow resumes once the retry finishes.
    job_failed: bool


@dataclass(frozen=True)
class DoneTask(TaskBase):
    kind: ClassVar[Literal["done"]] = "done"


@dataclass(frozen=True)
class StoppedTask(TaskBase):
    """Paused or withdrawn (by the experimenter or themselves), or screened out by a check."""

    kind: ClassVar[Literal["stopped"]] = "stopped"
    reason: Literal["paused", "withdrawn", "screened_out"]


Task = (
    ConsentTask
    | InstructionsTask
    | WatchRobotTask
    | TeleopTask
    | ReviewTask
    | LabelTask
    | InterventionTask
    | QuestionnaireTask
    | QuizTask
    | WaitingTask
    | DoneTask
    | StoppedTask
)
#: Every task class, for whoever needs the whole vocabulary (the API's contract test).
TASK_TYPES: tuple[type[TaskBase], ...] = (
    ConsentTask,
    InstructionsTask,
    WatchRobotTask,
    TeleopTask,
    ReviewTask,
    LabelTask,
    InterventionTask,
    QuestionnaireTask,
    QuizTask,
    WaitingTask,
    DoneTask,
    StoppedTask,
)


@dataclass(frozen=True)
class ParticipantState:
    """What the participant's page shows: who, where in the protocol, and the task."""

    code: str
    phase_index: int
    n_phases: int
    task: Task


class _Where(TypedDict):
    participant_id: int
    phase_index: int
    phase_id: str
    phase_kind: str
    block_id: str | None
    title: str | None


def _where(ctx: ParticipantContext, planned: PlannedPhase | None) -> _Where:
    if planned is None:
        return _Where(
            participant_id=ctx.participant.id,
            phase_index=-1,
            phase_id="",
            phase_kind="",
            block_id=None,
            title=None,
        )
    return _Where(
        participant_id=ctx.participant.id,
        phase_index=planned.index,
        phase_id=planned.phase.id,
        phase_kind=planned.phase.kind,
        block_id=planned.block_id,
        title=planned.phase.title,
    )


def job_progress(job: Job) -> JobProgress:
    """The job's progress report as a fraction done, epoch and loss (when it trains)."""
    progress = job.progress or {}
    epoch = progress.get("epoch")
    epochs = progress.get("max_epochs", progress.get("epochs"))
    fraction = progress.get("fraction")
    if fraction is None and isinstance(epoch, int) and isinstance(epochs, int) and epochs:
        fraction = epoch / epochs
    loss = progress.get("train_loss", progress.get("loss"))
    status = job.status.value
    return JobProgress(
        status=status,
        fraction=float(fraction) if isinstance(fraction, int | float) else 0.0,
        epoch=epoch if isinstance(epoch, int) else None,
        epochs=epochs if isinstance(epochs, int) else None,
        loss=float(loss) if isinstance(loss, int | float) and math.isfinite(loss) else None,
        message=str(progress.get("stage") or progress.get("message") or status),
    )


def _waiting(
    session: Session, ctx: ParticipantContext, planned: PlannedPhase, iteration: int | None
) -> WaitingTask:
    failed = repo.failed_jobs(session, ctx.participant.id)
    jobs = tuple(job_progress(j) for j in [*repo.open_jobs(session, ctx.participant.id), *failed])
    return WaitingTask(
        **_where(ctx, planned), iteration=iteration, jobs=jobs, job_failed=bool(failed)
    )


def _has_teleoperated(session: Session, participant_id: int) -> bool:
    return repo.has_trajectory(session, participant_id, HUMAN_DRIVEN, TrajectoryStatus.COMPLETE)


def get_current_task(session: Session, participant_id: int) -> Task:
    """What the participant should see now. May write bookkeeping: commit afterwards."""
    participant = get_participant(session, participant_id)
    ctx = context_of(session, participant)
    planned = ctx.current
    if participant.status == ParticipantStatus.WITHDRAWN:
        return StoppedTask(**_where(ctx, None), reason="withdrawn")
    if participant.status == ParticipantStatus.SCREENED_OUT:
        return StoppedTask(**_where(ctx, None), reason="screened_out")
    if participant.status == ParticipantStatus.PAUSED:
        return StoppedTask(**_where(ctx, planned), reason="paused")
    if planned is None:
        return DoneTask(**_where(ctx, None))
    where = _where(ctx, planned)
    phase = planned.phase
    settings = ctx.protocol.settings
    if isinstance(phase, ConsentPhase):
        return ConsentTask(**where, version=phase.version, text=phase.text)
    if isinstance(phase, InstructionsPhase):
        return InstructionsTask(**where, text=phase.text)
    if isinstance(phase, QuestionnairePhase):
        items = tuple(phase.scale_items())
        return QuestionnaireTask(**where, questionnaire=phase.questionnaire, items=items)
    if isinstance(phase, QuizPhase):
        attempts = repo.check_attempts(session, participant.id, planned.index)
        last = attempts[-1] if attempts else None
        return QuizTask(
            **where,
            questions=tuple(QuizQuestionView(q.id, q.text, q.options) for q in phase.questions),
            attempt=len(attempts),
            max_attempts=phase.max_attempts,
            wrong=tuple(last.details.get("wrong", ())) if last is not None else (),
        )
    if isinstance(phase, TrainEvaluatePhase):
        if final_evaluations_done(session, ctx, phase):
            advance(session, ctx)
            return get_current_task(session, participant_id)
        ensure_final_trainings(session, ctx, phase)
        return _waiting(session, ctx, planned, None)
    trajectories = repo.phase_trajectories(session, participant.id, planned.index)
    filled = filled_slots(trajectories)
    total = slot_count(phase, session, ctx, planned)
    if isinstance(phase, TELEOP_PHASES):
        pending = pending_review(trajectories)
        recording = next((t for t in trajectories if t.status == TrajectoryStatus.RECORDING), None)
        if recording is None and pending is not None:
            return ReviewTask(
                **where,
                n=total,
                done=len(filled),
                trajectory_id=pending.id,
                success=bool(pending.success),
                can_redo=True,
            )
        hc = isinstance(phase, HcDemosPhase)
        slot = recording.slot if recording is not None else next_slot(filled)
        return TeleopTask(
            **where,
            n=total,
            done=len(filled),
            slot=slot,
            attempt=(
                recording.attempt
                if recording is not None
                else sum(1 for t in trajectories if t.slot == slot)
            ),
            max_attempts=settings.max_hc_attempts if hc else 1,
            allow_redo=settings.allow_hc_redo and hc,
            rate_hz=settings.control_hz,
            horizon=settings.horizon,
            needs_device_check=not _has_teleoperated(session, participant.id),
            device_check=settings.device_check,
            trajectory=trajectory_info(session, recording) if recording is not None else None,
        )
    if isinstance(phase, HgIterationsPhase):
        recording = next((t for t in trajectories if t.status == TrajectoryStatus.RECORDING), None)
        k = next_slot(filled) // phase.n if recording is None else recording.iteration
        assert k is not None
        if recording is None:
            n = iteration_policy_size(ctx, planned, k)
            if repo.policy_for(session, participant.id, "hg", n) is None:
                request_training(session, participant.id, [("hg", n)])
                return _waiting(session, ctx, planned, k)
        return InterventionTask(
            **where,
            n=total,
            done=len(filled),
            iteration=k,
            rate_hz=settings.control_hz,
            speed=phase.speed,
            horizon=settings.horizon,
            trajectory=trajectory_info(session, recording) if recording is not None else None,
        )
    if isinstance(phase, WatchRobotPhase):
        ids = tuple(t.id for t in trajectories if t.kept)
        return WatchRobotTask(
            **where,
            n=phase.n,
            done=len(filled),
            trajectory_ids=ids,
            needs_rollout=len(ids) < phase.n,
        )
    # Labelling phases.
    iteration: int | None = None
    if isinstance(phase, RcIterationsPhase):
        iteration = next_slot(filled) // phase.n
    for traj in trajectories:
        if (
            traj.status == TrajectoryStatus.COMPLETE
            and not traj.kept
            and traj.discard_reason is None
        ):
            return LabelTask(
                **where,
                n=total,
                done=len(filled),
                iteration=traj.iteration,
                trajectory=trajectory_info(session, traj),
            )
    if isinstance(phase, RcIterationsPhase):
        assert iteration is not None
        n = iteration_policy_size(ctx, planned, iteration)
        if repo.policy_for(session, participant.id, "rc", n) is None:
            request_training(session, participant.id, [("rc", n)])
            return _waiting(session, ctx, planned, iteration)
    return LabelTask(
        **where,
        n=total,
        done=len(filled),
        iteration=iteration,
        trajectory=None,
    )


def participant_state(session: Session, participant_id: int) -> ParticipantState:
    """The participant's page: their code, phase and how many phases there are, the task."""
    task = get_current_task(session, participant_id)
    participant = get_participant(session, participant_id)
    return ParticipantState(
        code=participant.code,
        phase_index=participant.phase_index,
        n_phases=len(context_of(session, participant).plan),
        task=task,
    )
