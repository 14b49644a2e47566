"""The study's tables as typed SQLAlchemy 2 models.

Why the shapes are what they are:
- Everything an analyst needs to rebuild the study is a row: the protocol as run (a frozen
  snapshot with its hash), the counterbalanced order with its history, every step and every
  label version. Nothing lives only in memory or only in a file without a row naming it.
- Natural keys are enforced by the database — ``(trajectory_id, t)`` for steps,
  ``(trajectory_id, t, revision)`` for labels — so an idempotent resend can never duplicate.
- One active session per participant is a unique nullable column
  (:attr:`ParticipantSession.active_participant_id`), which both SQLite and PostgreSQL
  enforce without dialect-specific partial indexes.
- Relationships are ``lazy="raise"``: every query that needs related rows says so, which
  keeps the per-step write path free of accidental lazy loads.
- No personal data: participants are a pseudonymous code and the SHA-256 of their link token.
"""

from __future__ import annotations

import datetime as dt
import enum
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Enum,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class UTCDateTime(TypeDecorator[dt.datetime]):
    """Timezone-aware UTC datetimes on every backend (SQLite stores them naive)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: dt.datetime | None, dialect: Any) -> dt.datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            value = value.replace(tzinfo=dt.UTC)
        return value.astimezone(dt.UTC)

    def process_result_value(self, value: dt.datetime | None, dialect: Any) -> dt.datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=dt.UTC)
        return value.astimezone(dt.UTC)


def utcnow() -> dt.datetime:
    """Timezone-aware now; every server timestamp in the store is UTC."""
    return dt.datetime.now(dt.UTC)


class Base(DeclarativeBase):
    """Declarative base carrying the constraint naming convention Alembic relies on."""

    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map: ClassVar[dict[Any, Any]] = {
        dt.datetime: UTCDateTime(),
        dict[str, Any]: JSON,
        list[Any]: JSON,
    }


def _enum(cls: type[enum.Enum]) -> Enum:
    """Store enum values as plain strings (portable, readable in exports)."""
    return Enum(
        cls,
        native_enum=False,
        create_constraint=False,
        length=32,
        values_callable=lambda e: [m.value for m in e],
        validate_strings=True,
    )


class ParticipantStatus(enum.StrEnum):
    ACTIVE = "active"
    PAUSED = "paused"
    COMPLETED = "completed"
    WITHDRAWN = "withdrawn"
    #: Left by a check (a failed comprehension quiz); gets the protocol's screen-out code.
    SCREENED_OUT = "screened_out"


#: Statuses nobody leaves: the protocol is over for them.
FINAL_STATUSES = (
    ParticipantStatus.COMPLETED,
    ParticipantStatus.WITHDRAWN,
    ParticipantStatus.SCREENED_OUT,
)


class TrajectoryKind(enum.StrEnum):
    WATCH_ROBOT = "watch_robot"
    PRACTICE_HC = "practice_hc"
    PRACTICE_RC = "practice_rc"
    HC_DEMO = "hc_demo"
    RC_ROLLOUT = "rc_rollout"
    #: HG-DAgger: the robot drove, the participant took over where it went wrong.
    HG_ROLLOUT = "hg_rollout"
    EVALUATION = "evaluation"
    CONSISTENCY_TELEOP = "consistency_teleop"
    CONSISTENCY_RELABEL = "consistency_relabel"


class TrajectoryStatus(enum.StrEnum):
    RECORDING = "recording"
    COMPLETE = "complete"
    INCOMPLETE = "incomplete"


class Driver(enum.StrEnum):
    HUMAN = "human"
    ROBOT = "robot"


class JobStatus(enum.StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"


class JobKind(enum.StrEnum):
    TRAIN_POLICY = "train_policy"
    EVALUATE_POLICY = "evaluate_policy"


class Study(Base):
    __tablename__ = "studies"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    protocol_name: Mapped[str] = mapped_column(String(200))
    protocol_version: Mapped[str] = mapped_column(String(50))
    # The protocol as run: the validated document, frozen, with the hash of its canonical JSON.
    protocol_snapshot: Mapped[dict[str, Any]]
    protocol_sha256: Mapped[str] = mapped_column(String(64))
    protocol_source: Mapped[str] = mapped_column(Text)
    seed: Mapped[int] = mapped_column(Integer)
    #: The simulator's initial-state set the study draws from (`sim.STATE_SET_VERSION` at
    #: creation). Studies from before the column existed drew from v1.
    state_set_version: Mapped[str] = mapped_column(
        String(64), server_default=text("'singulation-states-v1'")
    )
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    participants: Mapped[list[Participant]] = relationship(back_populates="study", lazy="raise")


class Participant(Base):
    __tablename__ = "participants"
    __table_args__ = (
        UniqueConstraint("study_id", "code"),
        UniqueConstraint("study_id", "enrol_seq"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), index=True)
    code: Mapped[str] = mapped_column(String(32))
    enrol_seq: Mapped[int] = mapped_column(Integer)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    status: Mapped[ParticipantStatus] = mapped_column(
        _enum(ParticipantStatus), default=ParticipantStatus.ACTIVE
    )
    # Index into the participant's flattened phase sequence (see study.plan).
    phase_index: Mapped[int] = mapped_column(Integer, default=0)
    enrolled_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    completed_at: Mapped[dt.datetime | None]
    last_activity_at: Mapped[dt.datetime | None]

    study: Mapped[Study] = relationship(back_populates="participants", lazy="raise")


class OrderAssignment(Base):
    """The counterbalanced block order; append-only, the highest ``seq`` is current."""

    __tablename__ = "order_assignments"
    __table_args__ = (UniqueConstraint("participant_id", "seq"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    seq: Mapped[int] = mapped_column(Integer)
    block_order: Mapped[list[Any]]
    order_index: Mapped[int | None] = mapped_column(Integer)
    source: Mapped[str] = mapped_column(String(20))  # "balanced" or "override"
    reason: Mapped[str | None] = mapped_column(Text)
    assigned_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class PhaseProgress(Base):
    __tablename__ = "phase_progress"
    __table_args__ = (UniqueConstraint("participant_id", "phase_index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    phase_index: Mapped[int] = mapped_column(Integer)
    phase_id: Mapped[str] = mapped_column(String(100))
    kind: Mapped[str] = mapped_column(String(40))
    block_id: Mapped[str | None] = mapped_column(String(100))
    started_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    completed_at: Mapped[dt.datetime | None]


class ConsentRecord(Base):
    __tablename__ = "consent_records"
    __table_args__ = (UniqueConstraint("participant_id", "phase_index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    phase_index: Mapped[int] = mapped_column(Integer)
    consent_version: Mapped[str] = mapped_column(String(50))
    text_sha256: Mapped[str] = mapped_column(String(64))
    given_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class ParticipantSession(Base):
    """A connected browser. At most one active per participant, enforced by a unique column."""

    __tablename__ = "participant_sessions"

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    # Equal to participant_id while the session is active, NULL once ended: UNIQUE allows
    # any number of NULLs, so this is "one active session per participant".
    active_participant_id: Mapped[int | None] = mapped_column(
        ForeignKey("participants.id"), unique=True
    )
    session_key_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    client_info: Mapped[dict[str, Any]]
    started_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    last_seen_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    ended_at: Mapped[dt.datetime | None]
    end_reason: Mapped[str | None] = mapped_column(String(50))


class Trajectory(Base):
    __tablename__ = "trajectories"
    __table_args__ = (UniqueConstraint("participant_id", "phase_index", "slot", "attempt"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    phase_index: Mapped[int] = mapped_column(Integer)
    phase_id: Mapped[str] = mapped_column(String(100))
    kind: Mapped[TrajectoryKind] = mapped_column(_enum(TrajectoryKind))
    # Which learning conditions' datasets this trajectory feeds ("hc", "rc"); empty for
    # practice, watching and consistency trajectories.
    conditions: Mapped[list[Any]]
    iteration: Mapped[int | None] = mapped_column(Integer)
    slot: Mapped[int] = mapped_column(Integer)
    attempt: Mapped[int] = mapped_column(Integer, default=0)
    initial_state: Mapped[str] = mapped_column(Text)
    initial_state_seed: Mapped[int] = mapped_column(Integer)
    policy_id: Mapped[int | None] = mapped_column(ForeignKey("policies.id"))
    source_trajectory_id: Mapped[int | None] = mapped_column(ForeignKey("trajectories.id"))
    session_id: Mapped[int | None] = mapped_column(ForeignKey("participant_sessions.id"))
    status: Mapped[TrajectoryStatus] = mapped_column(
        _enum(TrajectoryStatus), default=TrajectoryStatus.RECORDING
    )
    success: Mapped[bool | None] = mapped_column(Boolean)
    # A trajectory is "kept" once it fills its slot; redone, abandoned or crashed ones are not.
    kept: Mapped[bool] = mapped_column(Boolean, default=False)
    accepted: Mapped[bool] = mapped_column(Boolean, default=False)
    discard_reason: Mapped[str | None] = mapped_column(String(100))
    labelled_at: Mapped[dt.datetime | None]
    started_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[dt.datetime | None]


class Step(Base):
    __tablename__ = "steps"
    __table_args__ = (UniqueConstraint("trajectory_id", "t"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    trajectory_id: Mapped[int] = mapped_column(ForeignKey("trajectories.id"))
    t: Mapped[int] = mapped_column(Integer)
    # Scene state *before* the control was executed, as canonical JSON (SceneState.to_json).
    state: Mapped[str] = mapped_column(Text)
    control_rotation: Mapped[float] = mapped_column(Float)
    control_extension: Mapped[float] = mapped_column(Float)
    raw_input: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    driver: Mapped[Driver] = mapped_column(_enum(Driver))
    client_time: Mapped[float | None] = mapped_column(Float)
    server_time: Mapped[dt.datetime | None]
    # Latency, a covariate of the human's data (NULL for synthetic and older rows): the
    # frame (its t) the browser showed when it sent the command, when the server received
    # the command and sent the next frame, the server's time on the step, and the round
    # trip that delivered the frame the command was chosen on and when it was shown.
    client_frame_t: Mapped[int | None] = mapped_column(Integer)
    server_received_at: Mapped[dt.datetime | None]
    server_step_ms: Mapped[float | None] = mapped_column(Float)
    server_sent_at: Mapped[dt.datetime | None]
    round_trip_ms: Mapped[float | None] = mapped_column(Float)
    frame_displayed_ms: Mapped[float | None] = mapped_column(Float)
    recorded_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    payload_sha256: Mapped[str] = mapped_column(String(64))


class TeleopPause(Base):
    """A teleoperated demonstration stood still: a reload, a reconnect, a take-over or the
    experimenter's pause. The page waited for "Continue"; `t` is the step it resumed at,
    `paused_at` when the last step before it was executed, `resumed_at` when step `t` was
    commanded."""

    __tablename__ = "teleop_pauses"

    id: Mapped[int] = mapped_column(primary_key=True)
    trajectory_id: Mapped[int] = mapped_column(ForeignKey("trajectories.id"), index=True)
    t: Mapped[int] = mapped_column(Integer)
    paused_at: Mapped[dt.datetime]
    resumed_at: Mapped[dt.datetime]
    seconds: Mapped[float] = mapped_column(Float)


class Label(Base):
    """One version of a retroactive correction; edits append a new revision."""

    __tablename__ = "labels"
    __table_args__ = (UniqueConstraint("trajectory_id", "t", "revision"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    trajectory_id: Mapped[int] = mapped_column(ForeignKey("trajectories.id"))
    step_id: Mapped[int] = mapped_column(ForeignKey("steps.id"), index=True)
    t: Mapped[int] = mapped_column(Integer)
    revision: Mapped[int] = mapped_column(Integer)
    rotation: Mapped[float] = mapped_column(Float)
    extension: Mapped[float] = mapped_column(Float)
    client_time: Mapped[float | None] = mapped_column(Float)
    #: How long after its frame was shown the label was given (browser-measured, ms).
    frame_delay_ms: Mapped[float | None] = mapped_column(Float)
    given_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    payload_sha256: Mapped[str] = mapped_column(String(64))


class QuestionnaireAnswer(Base):
    __tablename__ = "questionnaire_answers"
    __table_args__ = (UniqueConstraint("participant_id", "phase_index", "item_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    phase_index: Mapped[int] = mapped_column(Integer)
    phase_id: Mapped[str] = mapped_column(String(100))
    questionnaire: Mapped[str] = mapped_column(String(100))
    block_id: Mapped[str | None] = mapped_column(String(100))
    item_id: Mapped[str] = mapped_column(String(100))
    value: Mapped[float | None] = mapped_column(Float)
    text_value: Mapped[str | None] = mapped_column(Text)
    answered_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Policy(Base):
    __tablename__ = "policies"
    __table_args__ = (UniqueConstraint("participant_id", "condition", "n_demos"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    condition: Mapped[str] = mapped_column(String(10))
    iteration: Mapped[int] = mapped_column(Integer)
    n_demos: Mapped[int] = mapped_column(Integer)
    dataset_sha256: Mapped[str] = mapped_column(String(64))
    trajectory_ids: Mapped[list[Any]]
    preset: Mapped[str] = mapped_column(String(100))
    #: Only rows from before revision 0400 whose file was not on the migrating host: a
    #: path on the training host's disk. Newer weights live in `policy_weights`.
    weights_path: Mapped[str | None] = mapped_column(Text)
    #: The weights' content hash: the key of `PolicyWeights` (and of any object store).
    weights_sha256: Mapped[str] = mapped_column(String(64))
    training_metrics: Mapped[dict[str, Any]]
    code_version: Mapped[str] = mapped_column(String(100))
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id"))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class PolicyWeights(Base):
    """A policy's saved weights, named by their SHA-256: what a worker on one host hands to
    the web servers on others without a shared filesystem. Policies that share a dataset
    share one row; rows are never updated (the name is the content)."""

    __tablename__ = "policy_weights"

    sha256: Mapped[str] = mapped_column(String(64), primary_key=True)
    size_bytes: Mapped[int] = mapped_column(Integer)
    data: Mapped[bytes] = mapped_column(LargeBinary)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Evaluation(Base):
    __tablename__ = "evaluations"
    __table_args__ = (UniqueConstraint("policy_id", "state_index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    policy_id: Mapped[int] = mapped_column(ForeignKey("policies.id"))
    evaluation_set: Mapped[str] = mapped_column(String(100))
    state_index: Mapped[int] = mapped_column(Integer)
    success: Mapped[bool] = mapped_column(Boolean)
    steps: Mapped[int] = mapped_column(Integer)
    job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id"))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class Job(Base):
    __tablename__ = "jobs"
    __table_args__ = (Index("ix_jobs_status_priority", "status", "priority", "id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    kind: Mapped[JobKind] = mapped_column(_enum(JobKind))
    status: Mapped[JobStatus] = mapped_column(_enum(JobStatus), default=JobStatus.QUEUED)
    # Duplicate requests for the same work (same participant and dataset) return the same job.
    dedupe_key: Mapped[str] = mapped_column(String(200), unique=True)
    study_id: Mapped[int | None] = mapped_column(ForeignKey("studies.id"), index=True)
    participant_id: Mapped[int | None] = mapped_column(ForeignKey("participants.id"), index=True)
    payload: Mapped[dict[str, Any]]
    priority: Mapped[int] = mapped_column(Integer, default=100)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer, default=3)
    #: Back-off before the n-th retry: `retry_backoff_s` · 2^(n-1), capped (the queue).
    retry_backoff_s: Mapped[float] = mapped_column(Float, default=5.0, server_default=text("5"))
    #: A queued job waiting out its back-off is not claimed before this.
    not_before: Mapped[dt.datetime | None]
    lease_owner: Mapped[str | None] = mapped_column(String(200))
    lease_expires_at: Mapped[dt.datetime | None]
    heartbeat_at: Mapped[dt.datetime | None]
    progress: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    started_at: Mapped[dt.datetime | None]
    finished_at: Mapped[dt.datetime | None]


class AuditEvent(Base):
    """Append-only: no code path updates or deletes a row, and database triggers refuse it.

    ``study_id``/``participant_id`` are plain integers, not foreign keys, so that a log
    entry never blocks (or is cascaded by) the deletion of what it describes.
    """

    __tablename__ = "audit_events"

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    actor: Mapped[str] = mapped_column(String(200))
    action: Mapped[str] = mapped_column(String(100))
    study_id: Mapped[int | None] = mapped_column(Integer, index=True)
    participant_id: Mapped[int | None] = mapped_column(Integer)
    details: Mapped[dict[str, Any]]


ALL_TABLES = [t.name for t in Base.metadata.sorted_tables]
