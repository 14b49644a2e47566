"""Request and response bodies of the experimenter dashboard's API."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from lfd_study.api.limits import MAX_PROTOCOL_TEXT_CHARS
from lfd_study.api.participant.schemas import PoseFrameOut, SceneSpecOut


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ----------------------------------------------------------------------------------- auth


class LoginIn(_In):
    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=1024)


class SessionOut(BaseModel):
    username: str
    #: Send back in the ``X-CSRF-Token`` header of every state-changing request.
    csrf_token: str
    expires_at: dt.datetime


class OkOut(BaseModel):
    ok: bool = True


# -------------------------------------------------------------------------------- studies


class ProtocolFileOut(BaseModel):
    name: str
    title: str | None
    valid: bool


class ProtocolProblem(BaseModel):
    """One validation problem, as the protocol loader names it."""

    file: str
    field: str | None
    problem: str


class ProtocolErrorOut(BaseModel):
    detail: str
    error: Literal["ProtocolError"] = "ProtocolError"
    code: Literal["protocol_invalid"] = "protocol_invalid"
    problems: list[ProtocolProblem]


class CreateStudyIn(_In):
    """Either a protocol from `study_protocols/` (by file name) or an uploaded YAML text."""

    library_file: str | None = Field(default=None, max_length=200)
    upload_name: str | None = Field(default=None, max_length=200)
    upload_text: str | None = Field(default=None, max_length=MAX_PROTOCOL_TEXT_CHARS)
    name: str | None = Field(default=None, max_length=200)


class StudyOut(BaseModel):
    id: int
    name: str
    protocol_name: str
    protocol_version: str
    protocol_sha256: str
    created_at: dt.datetime
    participants: int
    blocks: list[str]


class EnrolIn(_In):
    n: int = Field(ge=1, le=200)


class EnrolmentOut(BaseModel):
    participant_id: int
    code: str
    block_order: list[str]
    link: str
    qr_svg: str


class EnrolOut(BaseModel):
    enrolled: list[EnrolmentOut]


class CounterbalanceRow(BaseModel):
    participant_id: int
    code: str
    enrol_seq: int
    block_order: list[str]
    order_index: int | None
    source: str
    reason: str | None
    assigned_at: dt.datetime


class CounterbalanceOut(BaseModel):
    blocks: list[str]
    rows: list[CounterbalanceRow]
    order_counts: dict[str, int]


class JobOut(BaseModel):
    id: int
    kind: str
    status: str
    attempts: int
    max_attempts: int
    #: A retry waiting out its back-off is not started before this.
    not_before: dt.datetime | None
    participant_id: int | None
    progress: dict[str, Any] | None
    error: str | None
    created_at: dt.datetime
    finished_at: dt.datetime | None


class ParticipantProgressOut(BaseModel):
    participant_id: int
    code: str
    status: str
    block_order: list[str]
    phase_index: int
    phases_total: int
    phase_id: str | None
    phase_kind: str | None
    block_id: str | None
    demos: dict[str, int]
    demos_in_phase: int
    waiting_for_training: bool
    training: list[JobOut]
    last_activity_at: dt.datetime | None
    connection: Literal["teleop", "session", "offline"]
    recording_trajectory_id: int | None
    #: p95 of the recent human steps' round trips (ms); flagged above the protocol's limit.
    round_trip_p95_ms: float | None = None
    latency_flagged: bool = False


class StudyDetailOut(BaseModel):
    study: StudyOut
    settings: dict[str, Any]
    phases: list[dict[str, Any]]
    counterbalance: CounterbalanceOut


class FailedJobOut(BaseModel):
    """A job that failed for good: its participant waits until the experimenter retries."""

    job: JobOut
    participant_code: str | None


class ProgressOut(BaseModel):
    study_id: int
    at: dt.datetime
    participants: list[ParticipantProgressOut]
    jobs: dict[str, int]
    failed_jobs: list[FailedJobOut]


# ---------------------------------------------------------------------------- participant


class TrajectoryRowOut(BaseModel):
    id: int
    kind: str
    phase_index: int
    phase_id: str
    conditions: list[str]
    iteration: int | None
    slot: int
    attempt: int
    status: str
    success: bool | None
    kept: bool
    discard_reason: str | None
    steps: int
    labels: int
    started_at: dt.datetime
    finished_at: dt.datetime | None


class PolicyOut(BaseModel):
    id: int
    condition: str
    iteration: int
    n_demos: int
    preset: str
    weights_sha256: str
    code_version: str
    created_at: dt.datetime
    training_metrics: dict[str, Any]
    evaluations: int
    successes: int
    success_rate: float | None
    evaluation_jobs: list[JobOut]


class ParticipantDetailOut(BaseModel):
    progress: ParticipantProgressOut
    order_history: list[CounterbalanceRow]
    trajectories: list[TrajectoryRowOut]
    policies: list[PolicyOut]
    jobs: list[JobOut]


class StatusIn(_In):
    status: Literal["active", "paused", "withdrawn"]
    reason: str = Field(min_length=1, max_length=500)


class JobRetryIn(_In):
    reason: str = Field(min_length=1, max_length=500)


class DeleteDataIn(_In):
    #: The participant's code, typed again: deletion cannot be undone.
    confirm_code: str = Field(min_length=1, max_length=32)
    reason: str = Field(min_length=1, max_length=500)


class DeletedOut(BaseModel):
    deleted: dict[str, int]


class OrderIn(_In):
    block_order: list[str] = Field(min_length=1, max_length=20)
    reason: str = Field(min_length=1, max_length=500)


class ReplayFrameOut(PoseFrameOut):
    #: The control executed from this state (normalised rotation, extension); None at the end.
    u: tuple[float, float] | None
    driver: str | None
    #: The latest retroactive label of this step, if any.
    label: tuple[float, float] | None


class ReplayOut(BaseModel):
    trajectory_id: int
    participant_id: int
    kind: str
    status: str
    success: bool | None
    control_hz: float
    scene: SceneSpecOut
    frames: list[ReplayFrameOut]


class LiveOut(BaseModel):
    """The participant's open trajectory, as committed so far (the read-only live view)."""

    participant_id: int
    trajectory_id: int | None
    kind: str | None
    status: str | None
    scene: SceneSpecOut | None
    frames: list[ReplayFrameOut]
    next_t: int


class EvaluateOut(BaseModel):
    job: JobOut
    queued: bool


# ---------------------------------------------------------------------------------- audit


class AuditEventOut(BaseModel):
    id: int
    at: dt.datetime
    actor: str
    action: str
    study_id: int | None
    participant_id: int | None
    details: dict[str, Any]


class AuditPageOut(BaseModel):
    events: list[AuditEventOut]
    next_before_id: int | None


# ------------------------------------------------------------------------------- analysis


class AnalysisOut(BaseModel):
    study_id: int
    result: dict[str, Any]
    figures: list[str]


# ------------------------------------------------------------------------ the server itself


class LatencyOut(BaseModel):
    """Milliseconds over about the last minute (since start when younger), from histograms."""

    count: int
    p50_ms: float | None
    p99_ms: float | None


class ServerMetricsOut(BaseModel):
    """The web process's own figures, as `/metrics` has them (the dashboard's Server panel)."""

    sessions_live: int
    episodes_live: int
    steps_per_second: float
    steps_stored: int
    #: step, turnaround, start, end, commit (see docs/operations.md).
    latency: dict[str, LatencyOut]
    #: Jobs by status: queued, running, done, failed.
    jobs: dict[str, int]
    rss_mb: float | None
