"""Request and response bodies of the participant API (they feed the generated TS types)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from lfd_study.api.limits import (
    MAX_ANSWER_TEXT_CHARS,
    MAX_ANSWERS,
    MAX_ANSWERS_TOTAL_TEXT_CHARS,
    MAX_ITEM_ID_CHARS,
)

Finite = Annotated[float, Field(allow_inf_nan=False)]
Unit = Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


# ---------------------------------------------------------------------------------- scene


class ShapeOut(BaseModel):
    vertices: list[tuple[float, float]]


class SceneSpecOut(BaseModel):
    """Everything static about an episode's picture (the colour render's geometry and
    colours); poses then arrive per step."""

    bounds: tuple[float, float, float, float]
    arm_base: tuple[float, float]
    base_radius: float
    arm_width: float
    gripper_radius: float
    success_distance: float
    table_color: str
    object_color: str
    object_edge_color: str
    arm_color: str
    gripper_color: str
    success_color: str
    bodies: list[ShapeOut]


class PoseFrameOut(BaseModel):
    """One state: arm (rotation rad, extension cm, gripper x, y) and each body's (x, y, angle)."""

    t: int
    arm: tuple[float, float, float, float]
    bodies: list[tuple[float, float, float]]
    success: bool


class ControlBoundsOut(BaseModel):
    rotation_deg: float
    extension_cm: float


# ---------------------------------------------------------------------------------- tasks


class _Task(BaseModel):
    phase_index: int
    phase_id: str
    title: str


class ConsentTask(_Task):
    kind: Literal["consent"] = "consent"
    version: str
    text: str


class InstructionsTask(_Task):
    kind: Literal["instructions"] = "instructions"
    text: str


class WatchRobotTask(_Task):
    kind: Literal["watch_robot"] = "watch_robot"
    n: int


class DeviceCheckOut(BaseModel):
    min_width: int
    min_height: int
    max_rtt_ms: float
    require_canvas: bool


class TeleopTask(_Task):
    """Teleoperate one episode over the WebSocket (practice, HC demo or consistency demo)."""

    kind: Literal["teleop"] = "teleop"
    phase_kind: str
    slot: int
    n: int
    attempt: int
    max_attempts: int
    allow_redo: bool
    rate_hz: float
    horizon: int
    #: The device check ("press any button", live axes) is shown before the first demo.
    needs_device_check: bool
    #: An unfinished episode to resume at this step (a reload, a dropped connection).
    resume_t: int | None
    done: int
    #: What the device check holds the browser to (the protocol's thresholds).
    device_check: DeviceCheckOut


class ReviewTask(_Task):
    """A demonstration ended without success: redo it or keep it."""

    kind: Literal["review"] = "review"
    phase_kind: str
    trajectory_id: int
    success: bool
    can_redo: bool
    n: int
    done: int


class LabelTask(_Task):
    """Label one rollout retroactively (practice, RC iteration or consistency relabel)."""

    kind: Literal["label"] = "label"
    phase_kind: str
    n: int
    done: int
    iteration: int | None


class InterventionTask(_Task):
    """Watch the robot drive with its policy and take over where it goes wrong (HG)."""

    kind: Literal["intervene"] = "intervene"
    n: int
    done: int
    iteration: int
    rate_hz: float
    #: Playback rate relative to rate_hz (1.0 real time, 0.5 half speed).
    speed: float
    horizon: int
    #: An unfinished rollout to resume at this step (a reload, a dropped connection).
    resume_t: int | None


class QuestionItemOut(BaseModel):
    id: str
    text: str
    type: Literal["likert", "text", "tlx"]
    min: float
    max: float
    step: float
    required: bool
    max_length: int
    anchors: tuple[str, str] | None = None


class QuestionnaireTask(_Task):
    kind: Literal["questionnaire"] = "questionnaire"
    questionnaire: str
    items: list[QuestionItemOut]


class QuizQuestionOut(BaseModel):
    id: str
    text: str
    options: list[str]


class QuizTask(_Task):
    """The comprehension quiz; `attempt` is the number (0-based) the next answer is."""

    kind: Literal["quiz"] = "quiz"
    questions: list[QuizQuestionOut]
    attempt: int
    max_attempts: int
    #: Questions the last attempt got wrong (empty before the first).
    wrong: list[str]


class JobProgressOut(BaseModel):
    status: str
    fraction: float
    epoch: int | None = None
    epochs: int | None = None
    loss: float | None = None
    message: str


class WaitingTask(_Task):
    kind: Literal["waiting"] = "waiting"
    reason: str
    jobs: list[JobProgressOut]
    #: Training failed for good; `reason` then says the experimenter has been told.
    job_failed: bool


class CompletionOut(BaseModel):
    """The panel's code for how the participation ended, and where to go next."""

    ending: Literal["completed", "screened_out", "withdrawn"]
    code: str | None
    redirect_url: str | None
    redirect_delay_s: float
    redirect_problem: str | None


class DoneTask(_Task):
    kind: Literal["done"] = "done"
    text: str
    completion: CompletionOut | None = None


class StoppedTask(_Task):
    """Paused or withdrawn (by the experimenter or themselves), or screened out by a check."""

    kind: Literal["stopped"] = "stopped"
    reason: Literal["paused", "withdrawn", "screened_out"]
    text: str
    completion: CompletionOut | None = None


Task = Annotated[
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
    | StoppedTask,
    Field(discriminator="kind"),
]


class ParticipantStateOut(BaseModel):
    """Where the server says the participant is; the browser renders exactly this."""

    code: str
    phase_index: int
    n_phases: int
    task: Task


# ---------------------------------------------------------------------------------- inputs


class ConsentIn(_In):
    phase_index: int = Field(ge=0, le=10_000)
    version: str = Field(max_length=50)
    agree: bool


class AdvanceIn(_In):
    """Leave an informational phase (instructions, watching the robot)."""

    phase_index: int = Field(ge=0, le=10_000)


class AnswerIn(_In):
    item_id: str = Field(max_length=MAX_ITEM_ID_CHARS)
    value: Finite | None = Field(default=None, ge=-1e6, le=1e6)
    text: str | None = Field(default=None, max_length=MAX_ANSWER_TEXT_CHARS)


class QuestionnaireIn(_In):
    # `api.limits` sizes this route's body bound from these bounds (no docstring: it would
    # change the published schema for a comment).
    phase_index: int = Field(ge=0, le=10_000)
    answers: list[AnswerIn] = Field(max_length=MAX_ANSWERS)

    @model_validator(mode="after")
    def _bounded_text(self) -> QuestionnaireIn:
        total = sum(len(a.text or "") for a in self.answers)
        if total > MAX_ANSWERS_TOTAL_TEXT_CHARS:
            raise ValueError(
                f"the answers' texts are {total} characters together; "
                f"at most {MAX_ANSWERS_TOTAL_TEXT_CHARS} are accepted at once"
            )
        return self


class LabelIn(_In):
    """A correction for step `t`: what the robot should have done (normalised controls).

    `revision` 1 is the first label of the step, 2 its first edit...: a resend of the same
    revision is a harmless duplicate, a different value under it a conflict.
    """

    rotation: Unit
    extension: Unit
    revision: int = Field(ge=1, le=10_000)
    client_time: Finite | None = Field(default=None, ge=0, le=1e13)
    #: How long after the frame was shown the label was given (ms, the browser's clock).
    frame_delay_ms: Finite | None = Field(default=None, ge=0, le=1e9)


class TeleopDecisionIn(_In):
    """After an unsuccessful demo: redo it, or keep it and go on."""

    phase_index: int = Field(ge=0, le=10_000)
    trajectory_id: int = Field(ge=0, le=2**53)
    redo: bool


# ---------------------------------------------------------------------------------- outputs


class LabelOut(BaseModel):
    t: int
    rotation: float
    extension: float
    revision: int


class LabellingReplayOut(BaseModel):
    """A whole rollout, sent before playback so that scrubbing is instant."""

    trajectory_id: int
    phase_index: int
    kind: str
    scene: SceneSpecOut
    frames: list[PoseFrameOut]
    #: Controls the robot executed at each step (normalised), drawn faintly for context.
    executed: list[tuple[float, float]]
    labels: list[LabelOut]
    rate_hz: float
    playback_speed: float
    required_steps: int
    bounds: ControlBoundsOut
    #: The robot executed these controls; hidden when relabelling one's own demos.
    show_executed: bool


class LabelAck(BaseModel):
    """Acknowledged only after the label's transaction committed."""

    trajectory_id: int
    t: int
    revision: int
    duplicate: bool
    labelled_steps: int
    total_steps: int
    required_steps: int


class WatchOut(BaseModel):
    """A successful rollout of the trained robot, for the watch phase."""

    phase_index: int
    scene: SceneSpecOut
    frames: list[PoseFrameOut]
    rate_hz: float
    success: bool


class TeleopPreviewOut(BaseModel):
    """The pile the next demonstration starts from, shown before Begin."""

    phase_index: int
    scene: SceneSpecOut
    frame: PoseFrameOut


class OkOut(BaseModel):
    ok: bool = True
