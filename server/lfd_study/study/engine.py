"""The study engine: the one service layer the web app, the CLI and the simulator call.

Every function takes a SQLAlchemy :class:`~sqlalchemy.orm.Session` and **never commits**:
the caller's unit of work (:func:`lfd_study.db.unit_of_work`, or the web request's session
dependency) commits, and only then may the write be acknowledged to a browser. Functions
validate everything before they write, so an :class:`~lfd_study.study.errors.AppError`
means nothing was written (and the caller rolls back anyway).

The server owns each participant's place: ``participants.phase_index`` indexes the
participant's flattened phase sequence (their counterbalanced block order applied to the
protocol, see :meth:`Protocol.plan`). Every participant-facing call names the phase it
belongs to and is refused with :class:`WrongPhase` otherwise, which is what makes a stale
tab or the back button harmless.

API (``s`` is a Session; ids are database keys):

Studies and participants
    ``create_study(s, protocol, source, name=None, actor=...) -> Study``
    ``enrol(s, study_id, n, actor=...) -> list[Enrolment]`` (token shown once, hash stored)
    ``participant_for_token(s, token) -> Participant``
    ``override_order(s, participant_id, block_order, reason, actor)`` (audited)
    ``set_participant_status(s, participant_id, status, reason, actor)`` (pause/resume/withdraw)
    ``study_status(s, study_id) -> StudyStatus``

Browser sessions (one active per participant, enforced by a unique column)
    ``open_session(s, participant_id, client_info, takeover=False) -> OpenedSession``
    ``touch_session(s, session_id)``; ``close_session(s, session_id, reason)``

The participant's place
    ``get_current_task(s, participant_id) -> Task`` (may write phase bookkeeping: commit it)
    ``give_consent(s, pid, phase_index, version)``; ``complete_phase(s, pid, phase_index)``
    ``answer_questionnaire(s, pid, phase_index, answers) -> WriteAck``

Teleoperation (practice_hc, hc_demos, consistency_teleop)
    ``start_trajectory(s, pid, phase_index, session_id=None) -> TrajectoryInfo``
    (returns the open trajectory if there is one: a reload resumes it at ``next_t``)
    ``record_steps(s, trajectory_id, steps) -> StepsAck`` (batch; highest committed t)
    ``finish_trajectory(s, trajectory_id, success) -> FinishResult``
    ``decide_trajectory(s, trajectory_id, redo)`` (after an unsuccessful demo, if allowed)
    ``abandon_trajectory(s, trajectory_id, reason)``; ``recover_interrupted(s)`` at start-up

Robot rollouts and labelling (watch_robot, practice_rc, rc_iterations, consistency_relabel)
    ``plan_robot_rollout(s, pid, phase_index) -> RolloutPlan`` (read only)
    ``execute_rollout(plan, runtime) -> Rollout`` (no database: run it outside a transaction)
    ``store_robot_rollout(s, plan, rollout) -> TrajectoryInfo``
    ``start_robot_rollout(s, pid, phase_index, runtime)`` = the three above in one go
    ``start_relabel(s, pid, phase_index) -> TrajectoryInfo`` (a copy of an own teleop demo)
    ``record_label(s, trajectory_id, t, rotation, extension, revision=1) -> LabelAck``
    ``finish_labelling(s, trajectory_id) -> FinishResult``

Training (see :mod:`lfd_study.study.jobs` for the worker side)
    ``request_training(s, pid, [(condition, n_demos), ...]) -> list[Job]`` (deduplicated)

Idempotency: a resent step, label, answer or consent with the same payload is answered as
a duplicate (``duplicate=True`` / counted in ``StepsAck.duplicates``); a different payload
under the same key raises :class:`Conflict`.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import itertools
import json
import math
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any
from typing import Protocol as TypingProtocol

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from lfd_study.db.models import (
    AuditEvent,
    ConsentRecord,
    Driver,
    Evaluation,
    Job,
    JobKind,
    JobStatus,
    Label,
    OrderAssignment,
    Participant,
    ParticipantSession,
    ParticipantStatus,
    PhaseProgress,
    Policy,
    QuestionnaireAnswer,
    Step,
    Study,
    Trajectory,
    TrajectoryKind,
    TrajectoryStatus,
    utcnow,
)
from lfd_study.study import repository as repo
from lfd_study.study.counterbalance import order_for
from lfd_study.study.errors import (
    Conflict,
    InvalidInput,
    NotFound,
    SessionConflict,
    WrongPhase,
)
from lfd_study.study.protocol import (
    CONDITIONS,
    ConsentPhase,
    ConsistencyRelabelPhase,
    ConsistencyTeleopPhase,
    HcDemosPhase,
    InstructionsPhase,
    PlannedPhase,
    PracticeHcPhase,
    PracticeRcPhase,
    Protocol,
    QuestionnairePhase,
    RcIterationsPhase,
    TrainEvaluatePhase,
    WatchRobotPhase,
    protocol_from_snapshot,
)

SYSTEM = "system"
CONTROL_TOLERANCE = 1e-9
TOKEN_BYTES = 32  # 256-bit participant link tokens


class TrainingPending(Conflict):
    """The policy this phase needs is still being trained; the browser shows a wait screen."""

    code = "training_pending"


# --- small value types ---------------------------------------------------------------------


@dataclass(frozen=True)
class Enrolment:
    participant_id: int
    code: str
    token: str
    block_order: list[str]


@dataclass(frozen=True)
class OpenedSession:
    session_id: int
    session_key: str
    replaced_session_id: int | None


@dataclass(frozen=True)
class Task:
    """Where the participant is and what they should be shown."""

    kind: str
    participant_id: int
    phase_index: int | None
    phase_id: str | None
    phase_kind: str | None
    block_id: str | None
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TrajectoryInfo:
    trajectory_id: int
    kind: str
    phase_index: int
    slot: int
    attempt: int
    iteration: int | None
    initial_state: str
    next_t: int
    status: str
    policy_id: int | None = None


@dataclass(frozen=True)
class StepIn:
    """One executed control step as the server's simulation recorded it.

    ``state`` is the scene *before* the control (SceneState JSON or its dict); ``control``
    is the normalised control actually executed, in [-1, 1]².
    """

    t: int
    state: str | Mapping[str, Any]
    control: tuple[float, float]
    driver: str = Driver.HUMAN.value
    raw_input: Mapping[str, Any] | None = None
    client_time: float | None = None
    server_time: dt.datetime | None = None


@dataclass(frozen=True)
class StepsAck:
    trajectory_id: int
    highest_t: int  # highest t stored for the trajectory (-1 when none)
    inserted: int
    duplicates: int


@dataclass(frozen=True)
class LabelAck:
    trajectory_id: int
    t: int
    revision: int
    duplicate: bool


@dataclass(frozen=True)
class WriteAck:
    duplicate: bool
    task: Task | None = None


@dataclass(frozen=True)
class FinishResult:
    trajectory_id: int
    status: str
    success: bool | None
    kept: bool
    awaiting_decision: bool
    duplicate: bool


@dataclass(frozen=True)
class RolloutPlan:
    participant_id: int
    phase_index: int
    kind: str
    slot: int
    attempt: int
    iteration: int | None
    initial_state: str
    initial_state_seed: int
    policy_id: int | None
    policy_path: str | None
    policy_preset: str | None
    settings: dict[str, Any]
    existing_trajectory_id: int | None = None


@dataclass(frozen=True)
class RolloutResult:
    states: list[str]
    controls: list[tuple[float, float]]
    success: bool


class RolloutRuntime(TypingProtocol):
    """What robot rollouts need from the simulator and the learner (see study.runtime)."""

    def run(self, plan: RolloutPlan) -> RolloutResult: ...


@dataclass(frozen=True)
class ParticipantSummary:
    participant_id: int
    code: str
    status: str
    block_order: list[str]
    phase_index: int
    phase_id: str | None
    demos: dict[str, int]
    policies: int
    evaluations_complete: int


@dataclass(frozen=True)
class StudyStatus:
    study_id: int
    name: str
    protocol: str
    protocol_sha256: str
    participants: list[ParticipantSummary]
    order_counts: dict[str, int]
    jobs: dict[str, int]


# --- helpers ------------------------------------------------------------------------------


def sha256_hex(text: str | bytes) -> str:
    return hashlib.sha256(text.encode() if isinstance(text, str) else text).hexdigest()


def token_hash(token: str) -> str:
    return sha256_hex(token)


def canonical_json(value: Any) -> str:
    try:
        return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"not JSON-serialisable without NaN/Infinity: {exc}") from exc


@dataclass
class _ParsedProtocol:
    """A study's protocol parsed once, with the phase plan of every block order asked for."""

    protocol: Protocol
    plans: dict[tuple[str, ...], tuple[PlannedPhase, ...]] = field(default_factory=dict)

    def plan(self, order: tuple[str, ...]) -> tuple[PlannedPhase, ...]:
        plan = self.plans.get(order)
        if plan is None:
            plan = self.plans[order] = tuple(self.protocol.plan(order))
        return plan


#: Parsed protocols by the SHA-256 of their canonical snapshot. The snapshot of a study is
#: written once, with its hash, so the hash alone names it; without this, every step batch
#: re-serialised the whole snapshot just to look its parse up (on the database thread,
#: competing with live sockets for the interpreter).
_PARSED_BY_SHA: dict[str, _ParsedProtocol] = {}
_MAX_CACHED_PROTOCOLS = 64


def _parsed(study: Study) -> _ParsedProtocol:
    parsed = _PARSED_BY_SHA.get(study.protocol_sha256)
    if parsed is None:
        parsed = _ParsedProtocol(protocol_from_snapshot(study.protocol_snapshot))
        if parsed.protocol.sha256() != study.protocol_sha256:
            # A snapshot that does not match its hash is served, never cached by it.
            return parsed
        if len(_PARSED_BY_SHA) >= _MAX_CACHED_PROTOCOLS:
            _PARSED_BY_SHA.pop(next(iter(_PARSED_BY_SHA)))
        _PARSED_BY_SHA[study.protocol_sha256] = parsed
    return parsed


def study_protocol(study: Study) -> Protocol:
    """The study's protocol, parsed once per process (checked against its stored hash)."""
    return _parsed(study).protocol


def study_plan(study: Study, order: Sequence[str]) -> tuple[PlannedPhase, ...]:
    """The phases a participant with block order `order` goes through (cached)."""
    return _parsed(study).plan(tuple(order))


def audit(
    session: Session,
    actor: str,
    action: str,
    *,
    study_id: int | None = None,
    participant_id: int | None = None,
    **details: Any,
) -> None:
    """Append to the audit log (the only write path the log has)."""
    session.add(
        AuditEvent(
            actor=actor,
            action=action,
            study_id=study_id,
            participant_id=participant_id,
            details=json.loads(canonical_json(details)),
        )
    )


def _finite_control(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidInput(f"{name} must be a number, got {type(value).__name__}")
    x = float(value)
    if not math.isfinite(x):
        raise InvalidInput(f"{name} must be finite, got {x}")
    if abs(x) > 1.0 + CONTROL_TOLERANCE:
        raise InvalidInput(f"{name}={x} is outside the normalised control bounds [-1, 1]")
    return max(-1.0, min(1.0, x))


def _control_pair(value: Any, what: str) -> tuple[float, float]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise InvalidInput(f"{what} must be a pair (rotation, extension)")
    return _finite_control(f"{what}.rotation", value[0]), _finite_control(
        f"{what}.extension", value[1]
    )


@dataclass
class _Ctx:
    study: Study
    participant: Participant
    protocol: Protocol
    order: list[str]
    plan: tuple[PlannedPhase, ...]

    def phase(self, index: int) -> PlannedPhase | None:
        return self.plan[index] if 0 <= index < len(self.plan) else None

    @property
    def current(self) -> PlannedPhase | None:
        return self.phase(self.participant.phase_index)


def _participant(session: Session, participant_id: int) -> Participant:
    participant = repo.get_participant(session, participant_id)
    if participant is None:
        raise NotFound(f"participant {participant_id} does not exist")
    return participant


def _ctx(session: Session, participant: Participant) -> _Ctx:
    study = repo.get_study(session, participant.study_id)
    if study is None:  # pragma: no cover - FK guarantees it
        raise NotFound(f"study {participant.study_id} does not exist")
    assignment = repo.current_order(session, participant.id)
    order = list(assignment.block_order) if assignment else []
    parsed = _parsed(study)
    return _Ctx(study, participant, parsed.protocol, order, parsed.plan(tuple(order)))


def _require_active(participant: Participant) -> None:
    if participant.status != ParticipantStatus.ACTIVE:
        raise Conflict(f"participant {participant.code} is {participant.status.value}")


def _require_phase(ctx: _Ctx, phase_index: int, kinds: tuple[type, ...]) -> PlannedPhase:
    _require_active(ctx.participant)
    current = ctx.participant.phase_index
    if phase_index != current:
        where = ctx.phase(current)
        name = f"{where.phase.id} ({where.phase.kind})" if where else "done"
        raise WrongPhase(
            f"participant {ctx.participant.code} is in phase {current} {name}, not {phase_index}"
        )
    planned = ctx.phase(phase_index)
    if planned is None:
        raise WrongPhase(f"participant {ctx.participant.code} has finished the protocol")
    if not isinstance(planned.phase, kinds):
        wanted = "/".join(k.model_fields["kind"].annotation.__args__[0] for k in kinds)  # type: ignore[attr-defined]
        raise WrongPhase(
            f"phase {phase_index} ({planned.phase.id}) is a {planned.phase.kind} phase, "
            f"not {wanted}"
        )
    return planned


def _touch(participant: Participant) -> None:
    participant.last_activity_at = utcnow()


def _actor(participant: Participant) -> str:
    return f"participant:{participant.code}"


# --- studies and enrolment ----------------------------------------------------------------


def create_study(
    session: Session,
    protocol: Protocol,
    source: str,
    *,
    name: str | None = None,
    actor: str = SYSTEM,
) -> Study:
    """Freeze `protocol` (validated snapshot + SHA-256 + source text) into a new study."""
    from lfd_study.study.world import sampled_state_set

    study = Study(
        name=name or protocol.title,
        protocol_name=protocol.name,
        protocol_version=protocol.version,
        protocol_snapshot=json.loads(protocol.canonical_json()),
        protocol_sha256=protocol.sha256(),
        protocol_source=source,
        seed=protocol.settings.seed,
        state_set_version=sampled_state_set(),
    )
    session.add(study)
    session.flush()
    audit(
        session,
        actor,
        "study.create",
        study_id=study.id,
        protocol=protocol.name,
        protocol_sha256=study.protocol_sha256,
    )
    return study


def get_study(session: Session, study_id: int) -> Study:
    study = repo.get_study(session, study_id)
    if study is None:
        raise NotFound(f"study {study_id} does not exist")
    return study


def enrol(session: Session, study_id: int, n: int = 1, *, actor: str = SYSTEM) -> list[Enrolment]:
    """Enrol `n` participants with balanced block orders; returns their link tokens.

    The token is returned once and only its SHA-256 is stored. The order comes from the
    participant's enrolment sequence number, so it is deterministic and never recomputed.
    """
    if n < 1 or n > 1000:
        raise InvalidInput("n must be between 1 and 1000")
    study = get_study(session, study_id)
    protocol = study_protocol(study)
    seq = repo.next_enrol_seq(session, study_id)
    out: list[Enrolment] = []
    for i in range(n):
        token = secrets.token_urlsafe(TOKEN_BYTES)
        enrol_seq = seq + i
        participant = Participant(
            study_id=study.id,
            code=f"P{enrol_seq + 1:03d}",
            enrol_seq=enrol_seq,
            token_sha256=token_hash(token),
            phase_index=0,
        )
        session.add(participant)
        session.flush()
        index, order = order_for(protocol.block_ids, enrol_seq)
        session.add(
            OrderAssignment(
                participant_id=participant.id,
                seq=0,
                block_order=order,
                order_index=index,
                source="balanced",
            )
        )
        first = protocol.plan(order)[0]
        session.add(
            PhaseProgress(
                participant_id=participant.id,
                phase_index=0,
                phase_id=first.phase.id,
                kind=first.phase.kind,
                block_id=first.block_id,
            )
        )
        audit(
            session,
            actor,
            "participant.enrol",
            study_id=study.id,
            participant_id=participant.id,
            code=participant.code,
            block_order=order,
            order_index=index,
        )
        out.append(Enrolment(participant.id, participant.code, token, order))
    session.flush()
    return out


def participant_for_token(session: Session, token: str) -> Participant:
    """The participant a link token belongs to (tokens are compared by hash only)."""
    if not token or len(token) > 200:
        raise NotFound("unknown participant link")
    participant = repo.participant_by_token_hash(session, token_hash(token))
    if participant is None:
        raise NotFound("unknown participant link")
    return participant


def override_order(
    session: Session,
    participant_id: int,
    block_order: Sequence[str],
    *,
    reason: str,
    actor: str,
) -> OrderAssignment:
    """An experimenter's change of a participant's block order (audited, history kept).

    Refused once the participant has entered the counterbalanced part: their data so far
    would no longer match the order on record.
    """
    participant = _participant(session, participant_id)
    ctx = _ctx(session, participant)
    if sorted(block_order) != sorted(ctx.protocol.block_ids):
        raise InvalidInput(
            f"block order {list(block_order)} is not a permutation of "
            f"{list(ctx.protocol.block_ids)}"
        )
    if not reason.strip():
        raise InvalidInput("an order override needs a reason")
    first_block = next((p.index for p in ctx.plan if p.block_id is not None), None)
    if first_block is not None and participant.phase_index >= first_block:
        raise Conflict(f"participant {participant.code} has already started the blocks")
    current = repo.current_order(session, participant_id)
    seq = current.seq + 1 if current else 0
    assignment = OrderAssignment(
        participant_id=participant_id,
        seq=seq,
        block_order=list(block_order),
        order_index=None,
        source="override",
        reason=reason,
    )
    session.add(assignment)
    audit(
        session,
        actor,
        "participant.order_override",
        study_id=participant.study_id,
        participant_id=participant_id,
        previous=current.block_order if current else None,
        block_order=list(block_order),
        reason=reason,
    )
    session.flush()
    return assignment


def set_participant_status(
    session: Session,
    participant_id: int,
    status: ParticipantStatus,
    *,
    reason: str,
    actor: str,
) -> Participant:
    """Pause, resume or withdraw a participant (withdrawn data is kept, audited)."""
    participant = _participant(session, participant_id)
    if participant.status in (ParticipantStatus.COMPLETED, ParticipantStatus.WITHDRAWN):
        raise Conflict(f"participant {participant.code} is {participant.status.value}")
    if status == ParticipantStatus.COMPLETED:
        raise InvalidInput("completion is reached by finishing the protocol")
    previous = participant.status
    participant.status = status
    if status == ParticipantStatus.WITHDRAWN:
        for traj in repo.phase_trajectories(session, participant.id, participant.phase_index):
            if traj.status == TrajectoryStatus.RECORDING:
                _mark_incomplete(traj, "withdrawn")
        active = repo.active_session(session, participant.id)
        if active is not None:
            _end_session(active, "withdrawn")
    audit(
        session,
        actor,
        "participant.status",
        study_id=participant.study_id,
        participant_id=participant.id,
        previous=previous.value,
        status=status.value,
        reason=reason,
    )
    session.flush()
    return participant


# --- browser sessions ---------------------------------------------------------------------


def _end_session(ps: ParticipantSession, reason: str) -> None:
    ps.active_participant_id = None
    ps.ended_at = utcnow()
    ps.end_reason = reason


def open_session(
    session: Session,
    participant_id: int,
    client_info: Mapping[str, Any] | None = None,
    *,
    takeover: bool = False,
) -> OpenedSession:
    """Open the participant's one active session; a second one is refused unless `takeover`.

    With ``takeover=True`` (the participant chose "continue here" in the new tab) the old
    session is ended first, in the same transaction. The database's unique column refuses a
    concurrent second session even if two requests race past the check here.
    """
    participant = _participant(session, participant_id)
    _require_active(participant)
    replaced: int | None = None
    current = repo.active_session(session, participant_id)
    if current is not None:
        if not takeover:
            raise SessionConflict(
                f"participant {participant.code} already has an active session (another tab?)"
            )
        _end_session(current, "taken_over")
        replaced = current.id
        session.flush()
    key = secrets.token_urlsafe(TOKEN_BYTES)
    ps = ParticipantSession(
        participant_id=participant_id,
        active_participant_id=participant_id,
        session_key_sha256=sha256_hex(key),
        client_info=json.loads(canonical_json(dict(client_info or {}))),
    )
    session.add(ps)
    try:
        session.flush()
    except IntegrityError as exc:
        raise SessionConflict(
            f"participant {participant.code} already has an active session"
        ) from exc
    _touch(participant)
    audit(
        session,
        _actor(participant),
        "session.open",
        study_id=participant.study_id,
        participant_id=participant_id,
        session_id=ps.id,
        replaced_session_id=replaced,
    )
    return OpenedSession(ps.id, key, replaced)


def touch_session(session: Session, session_id: int) -> None:
    ps = session.get(ParticipantSession, session_id)
    if ps is None:
        raise NotFound(f"session {session_id} does not exist")
    if ps.active_participant_id is None:
        raise SessionConflict(f"session {session_id} has ended ({ps.end_reason})")
    ps.last_seen_at = utcnow()


def close_session(session: Session, session_id: int, reason: str = "closed") -> None:
    ps = session.get(ParticipantSession, session_id)
    if ps is None:
        raise NotFound(f"session {session_id} does not exist")
    if ps.active_participant_id is not None:
        _end_session(ps, reason)


# --- phase progression --------------------------------------------------------------------


def _advance(session: Session, ctx: _Ctx) -> None:
    """Complete the current phase and enter the next one (or finish the protocol)."""
    participant = ctx.participant
    now = utcnow()
    progress = repo.phase_progress(session, participant.id, participant.phase_index)
    if progress is not None and progress.completed_at is None:
        progress.completed_at = now
    participant.phase_index += 1
    nxt = ctx.current
    if nxt is None:
        participant.status = ParticipantStatus.COMPLETED
        participant.completed_at = now
        audit(
            session,
            SYSTEM,
            "participant.complete",
            study_id=participant.study_id,
            participant_id=participant.id,
        )
    else:
        session.add(
            PhaseProgress(
                participant_id=participant.id,
                phase_index=nxt.index,
                phase_id=nxt.phase.id,
                kind=nxt.phase.kind,
                block_id=nxt.block_id,
                started_at=now,
            )
        )
        _on_enter(session, ctx, nxt)
    session.flush()


def _on_enter(session: Session, ctx: _Ctx, planned: PlannedPhase) -> None:
    if isinstance(planned.phase, TrainEvaluatePhase):
        _ensure_final_trainings(session, ctx, planned.phase)
        if _final_evaluations_done(session, ctx, planned.phase):
            _advance(session, ctx)
    elif isinstance(planned.phase, RcIterationsPhase):
        n = _rc_policy_size(ctx, planned, 0)
        if repo.policy_for(session, ctx.participant.id, "rc", n) is None:
            request_training(session, ctx.participant.id, [("rc", n)])


def _rc_policy_size(ctx: _Ctx, planned: PlannedPhase, iteration: int) -> int:
    """Dataset size of θ_iteration for this rc_iterations phase."""
    before = sum(_phase_demo_count(p) for p in ctx.plan[: planned.index] if "rc" in p.conditions)
    assert isinstance(planned.phase, RcIterationsPhase)
    return before + iteration * planned.phase.n


def _phase_demo_count(planned: PlannedPhase) -> int:
    phase = planned.phase
    if isinstance(phase, RcIterationsPhase):
        return phase.n * phase.iterations
    if isinstance(phase, HcDemosPhase):
        return phase.n
    return 0


def _slots(phase: Any, session: Session, ctx: _Ctx, planned: PlannedPhase) -> int:
    if isinstance(phase, RcIterationsPhase):
        return int(phase.n * phase.iterations)
    if isinstance(phase, ConsistencyRelabelPhase):
        return len(_relabel_sources(session, ctx, phase))
    return int(phase.n)


def _filled_slots(trajectories: Sequence[Trajectory]) -> set[int]:
    return {t.slot for t in trajectories if t.kept}


# --- current task -------------------------------------------------------------------------

TELEOP_PHASES = (PracticeHcPhase, HcDemosPhase, ConsistencyTeleopPhase)
ROBOT_PHASES = (WatchRobotPhase, PracticeRcPhase, RcIterationsPhase)
LABEL_PHASES = (PracticeRcPhase, RcIterationsPhase, ConsistencyRelabelPhase)
TRAJECTORY_KIND = {
    "practice_hc": TrajectoryKind.PRACTICE_HC,
    "hc_demos": TrajectoryKind.HC_DEMO,
    "consistency_teleop": TrajectoryKind.CONSISTENCY_TELEOP,
    "watch_robot": TrajectoryKind.WATCH_ROBOT,
    "practice_rc": TrajectoryKind.PRACTICE_RC,
    "rc_iterations": TrajectoryKind.RC_ROLLOUT,
    "consistency_relabel": TrajectoryKind.CONSISTENCY_RELABEL,
}
LABELLABLE = (
    TrajectoryKind.PRACTICE_RC,
    TrajectoryKind.RC_ROLLOUT,
    TrajectoryKind.CONSISTENCY_RELABEL,
)
HUMAN_DRIVEN = (
    TrajectoryKind.PRACTICE_HC,
    TrajectoryKind.HC_DEMO,
    TrajectoryKind.CONSISTENCY_TELEOP,
)


def _info(session: Session, traj: Trajectory) -> TrajectoryInfo:
    top = repo.max_step_t(session, traj.id)
    return TrajectoryInfo(
        trajectory_id=traj.id,
        kind=traj.kind.value,
        phase_index=traj.phase_index,
        slot=traj.slot,
        attempt=traj.attempt,
        iteration=traj.iteration,
        initial_state=traj.initial_state,
        next_t=0 if top is None else top + 1,
        status=traj.status.value,
        policy_id=traj.policy_id,
    )


def _task(ctx: _Ctx, kind: str, planned: PlannedPhase | None, **data: Any) -> Task:
    return Task(
        kind=kind,
        participant_id=ctx.participant.id,
        phase_index=planned.index if planned else None,
        phase_id=planned.phase.id if planned else None,
        phase_kind=planned.phase.kind if planned else None,
        block_id=planned.block_id if planned else None,
        data=data,
    )


def _job_view(job: Job) -> dict[str, Any]:
    return {
        "job_id": job.id,
        "kind": job.kind.value,
        "status": job.status.value,
        "progress": job.progress,
        "targets": job.payload.get("targets"),
    }


def get_current_task(session: Session, participant_id: int) -> Task:
    """What the participant should see now. May write bookkeeping: commit afterwards."""
    participant = _participant(session, participant_id)
    ctx = _ctx(session, participant)
    planned = ctx.current
    if participant.status == ParticipantStatus.WITHDRAWN:
        return _task(ctx, "withdrawn", None)
    if participant.status == ParticipantStatus.PAUSED:
        return _task(ctx, "paused", planned)
    if planned is None:
        return _task(ctx, "done", None)
    phase = planned.phase
    settings = ctx.protocol.settings
    if isinstance(phase, ConsentPhase):
        return _task(ctx, "consent", planned, version=phase.version, text=phase.text)
    if isinstance(phase, InstructionsPhase):
        return _task(ctx, "instructions", planned, title=phase.title, text=phase.text)
    if isinstance(phase, QuestionnairePhase):
        items = [
            {
                "id": i.id,
                "text": i.text,
                "type": i.type,
                "min": i.min,
                "max": i.max,
                "step": i.step,
                "required": i.required,
            }
            for i in phase.scale_items()
        ]
        return _task(ctx, "questionnaire", planned, questionnaire=phase.questionnaire, items=items)
    if isinstance(phase, TrainEvaluatePhase):
        if _final_evaluations_done(session, ctx, phase):
            _advance(session, ctx)
            return get_current_task(session, participant_id)
        _ensure_final_trainings(session, ctx, phase)
        jobs = [_job_view(j) for j in repo.open_jobs(session, participant.id)]
        return _task(ctx, "wait_training", planned, jobs=jobs)
    trajectories = repo.phase_trajectories(session, participant.id, planned.index)
    filled = _filled_slots(trajectories)
    total = _slots(phase, session, ctx, planned)
    common = {"n": total, "done": len(filled)}
    if isinstance(phase, TELEOP_PHASES):
        for traj in trajectories:
            if traj.status == TrajectoryStatus.RECORDING:
                return _task(ctx, "teleop", planned, trajectory=_info(session, traj), **common)
        pending = _pending_review(trajectories)
        if pending is not None:
            return _task(
                ctx,
                "review",
                planned,
                trajectory_id=pending.id,
                success=pending.success,
                can_redo=True,
                **common,
            )
        slot = _next_slot(filled)
        return _task(
            ctx,
            "teleop",
            planned,
            trajectory=None,
            slot=slot,
            control_hz=settings.control_hz,
            horizon=settings.horizon,
            can_redo=settings.allow_hc_redo and isinstance(phase, HcDemosPhase),
            **common,
        )
    if isinstance(phase, WatchRobotPhase):
        ids = [t.id for t in trajectories if t.kept]
        return _task(
            ctx,
            "watch_robot",
            planned,
            trajectory_ids=ids,
            needs_rollout=len(ids) < phase.n,
            playback_speed=1.0,
            **common,
        )
    # Labelling phases.
    for traj in trajectories:
        if (
            traj.status == TrajectoryStatus.COMPLETE
            and not traj.kept
            and traj.discard_reason is None
        ):
            return _task(
                ctx,
                "label",
                planned,
                trajectory=_info(session, traj),
                labelled=repo.labelled_step_count(session, traj.id),
                steps=repo.step_count(session, traj.id),
                min_fraction=settings.labelling.min_fraction,
                playback_speed=settings.playback_speed,
                **common,
            )
    if isinstance(phase, RcIterationsPhase):
        iteration = _next_slot(filled) // phase.n
        n = _rc_policy_size(ctx, planned, iteration)
        if repo.policy_for(session, participant.id, "rc", n) is None:
            request_training(session, participant.id, [("rc", n)])
            jobs = [_job_view(j) for j in repo.open_jobs(session, participant.id)]
            return _task(ctx, "wait_training", planned, iteration=iteration, jobs=jobs, **common)
        return _task(ctx, "label", planned, trajectory=None, iteration=iteration, **common)
    return _task(ctx, "label", planned, trajectory=None, **common)


def _next_slot(filled: set[int]) -> int:
    slot = 0
    while slot in filled:
        slot += 1
    return slot


def _pending_review(trajectories: Sequence[Trajectory]) -> Trajectory | None:
    for traj in trajectories:
        if (
            traj.status == TrajectoryStatus.COMPLETE
            and not traj.kept
            and not traj.accepted
            and traj.discard_reason is None
        ):
            return traj
    return None


# --- consent, instructions, questionnaires ------------------------------------------------


def give_consent(session: Session, participant_id: int, phase_index: int, version: str) -> WriteAck:
    participant = _participant(session, participant_id)
    ctx = _ctx(session, participant)
    existing = (
        session.query(ConsentRecord)
        .filter_by(participant_id=participant_id, phase_index=phase_index)
        .one_or_none()
    )
    if existing is not None:
        if existing.consent_version != version:
            raise Conflict(f"consent already given for version {existing.consent_version}")
        return WriteAck(duplicate=True)
    planned = _require_phase(ctx, phase_index, (ConsentPhase,))
    assert isinstance(planned.phase, ConsentPhase)
    if version != planned.phase.version:
        raise InvalidInput(
            f"consent version {version!r} is not the protocol's {planned.phase.version!r}"
        )
    session.add(
        ConsentRecord(
            participant_id=participant_id,
            phase_index=phase_index,
            consent_version=version,
            text_sha256=sha256_hex(planned.phase.text),
        )
    )
    audit(
        session,
        _actor(participant),
        "consent.give",
        study_id=participant.study_id,
        participant_id=participant_id,
        version=version,
    )
    _touch(participant)
    _advance(session, ctx)
    return WriteAck(duplicate=False)


def complete_phase(session: Session, participant_id: int, phase_index: int) -> WriteAck:
    """Acknowledge an instructions or watch_robot phase (idempotent)."""
    participant = _participant(session, participant_id)
    ctx = _ctx(session, participant)
    if phase_index < participant.phase_index:
        done = ctx.phase(phase_index)
        if done is not None and isinstance(done.phase, InstructionsPhase | WatchRobotPhase):
            return WriteAck(duplicate=True)
    planned = _require_phase(ctx, phase_index, (InstructionsPhase, WatchRobotPhase))
    if isinstance(planned.phase, WatchRobotPhase):
        watched = _filled_slots(repo.phase_trajectories(session, participant_id, phase_index))
        if len(watched) < planned.phase.n:
            raise Conflict(f"watch {planned.phase.n} robot rollouts first ({len(watched)} so far)")
    _touch(participant)
    _advance(session, ctx)
    return WriteAck(duplicate=False)


def answer_questionnaire(
    session: Session,
    participant_id: int,
    phase_index: int,
    answers: Mapping[str, Any],
) -> WriteAck:
    """Store a whole questionnaire page at once (validated against the protocol's items)."""
    participant = _participant(session, participant_id)
    ctx = _ctx(session, participant)
    planned = ctx.phase(phase_index)
    if planned is None or not isinstance(planned.phase, QuestionnairePhase):
        raise WrongPhase(f"phase {phase_index} is not a questionnaire")
    phase = planned.phase
    cleaned = _validate_answers(phase, answers)
    stored = repo.questionnaire_answers(session, participant_id, phase_index)
    if stored:
        previous = {a.item_id: (a.value if a.text_value is None else a.text_value) for a in stored}
        if previous != cleaned:
            raise Conflict(f"questionnaire {phase.id} was already answered differently")
        return WriteAck(duplicate=True)
    _require_phase(ctx, phase_index, (QuestionnairePhase,))
    now = utcnow()
    for item_id, value in cleaned.items():
        session.add(
            QuestionnaireAnswer(
                participant_id=participant_id,
                phase_index=phase_index,
                phase_id=phase.id,
                questionnaire=phase.questionnaire,
                block_id=planned.block_id,
                item_id=item_id,
                value=value if isinstance(value, float) else None,
                text_value=value if isinstance(value, str) else None,
                answered_at=now,
            )
        )
    _touch(participant)
    _advance(session, ctx)
    return WriteAck(duplicate=False)


def _validate_answers(phase: QuestionnairePhase, answers: Mapping[str, Any]) -> dict[str, Any]:
    if not isinstance(answers, Mapping):
        raise InvalidInput("answers must be an object of item id → value")
    items = {i.id: i for i in phase.scale_items()}
    unknown = sorted(set(answers) - set(items))
    if unknown:
        raise InvalidInput(f"unknown questionnaire items {unknown}")
    cleaned: dict[str, Any] = {}
    for item_id, item in items.items():
        value = answers.get(item_id)
        if value is None or (isinstance(value, str) and item.type == "text" and not value.strip()):
            if item.required:
                raise InvalidInput(f"item {item_id!r} needs an answer")
            continue
        if item.type == "text":
            if not isinstance(value, str):
                raise InvalidInput(f"item {item_id!r} needs text")
            if len(value) > item.max_length:
                raise InvalidInput(f"item {item_id!r} is longer than {item.max_length} characters")
            cleaned[item_id] = value
            continue
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InvalidInput(f"item {item_id!r} needs a number")
        x = float(value)
        if not math.isfinite(x) or x < item.min or x > item.max:
            raise InvalidInput(f"item {item_id!r}={value} is outside [{item.min}, {item.max}]")
        if abs((x - item.min) / item.step - round((x - item.min) / item.step)) > 1e-9:
            raise InvalidInput(f"item {item_id!r}={value} is not on the scale's step {item.step}")
        cleaned[item_id] = x
    return cleaned


# --- teleoperated trajectories ------------------------------------------------------------


def _stream(ctx: _Ctx) -> int:
    """The participant's initial-state stream: one per participant, fixed by the study seed."""
    return (ctx.study.seed % 100_000) * 10_000 + ctx.participant.enrol_seq


#: Stream of the counterbalanced blocks' initial states, shared by every participant.
SHARED_BLOCK_STREAM = 9_999
#: Index offset of block data slots within that stream (clear of phase_index * 1000 + slot).
BLOCK_SLOT_BASE = 900_000


def _initial_state(ctx: _Ctx, phase_index: int, slot: int) -> tuple[str, int]:
    """The initial state of a trajectory slot, and its index in the stream it came from.

    Data slots of the counterbalanced blocks (HC demos, RC rollouts) draw from one stream
    shared by both conditions and every participant: HC demo k and RC rollout k of the
    block start from the same pile (common random numbers, so the conditions differ only
    in how data is collected), and the paper's Fig. 1 overlay of HC and RC trajectories on
    one initial state has every participant's paths. Other phases use the participant's
    own stream.
    """
    from lfd_study.study.world import initial_state_json, require_state_set, world_config

    require_state_set(ctx.study.id, ctx.study.state_set_version)
    config = world_config(ctx.protocol.settings)
    planned = ctx.phase(phase_index)
    if (
        planned is not None
        and planned.block_id is not None
        and isinstance(planned.phase, HcDemosPhase | RcIterationsPhase)
    ):
        index = BLOCK_SLOT_BASE + slot
        stream = (ctx.study.seed % 100_000) * 10_000 + SHARED_BLOCK_STREAM
        return initial_state_json(config, stream, index), index
    index = phase_index * 1000 + slot
    return initial_state_json(config, _stream(ctx), index), index


def start_trajectory(
    session: Session, participant_id: int, phase_index: int, *, session_id: int | None = None
) -> TrajectoryInfo:
    """Start (or resume) the participant's teleoperated trajectory in this phase."""
    participant = _participant(session, participant_id)
    ctx = _ctx(session, participant)
    planned = _require_phase(ctx, phase_index, TELEOP_PHASES)
    trajectories = repo.phase_trajectories(session, participant_id, phase_index)
    for traj in trajectories:
        if traj.status == TrajectoryStatus.RECORDING:
            return _info(session, traj)
    if _pending_review(trajectories) is not None:
        raise Conflict("decide whether to redo the last demonstration first")
    filled = _filled_slots(trajectories)
    slot = _next_slot(filled)
    if slot >= _slots(planned.phase, session, ctx, planned):  # pragma: no cover - advanced already
        raise WrongPhase("all trajectories of this phase are done")
    attempt = sum(1 for t in trajectories if t.slot == slot)
    state, seed = _initial_state(ctx, phase_index, slot)
    traj = Trajectory(
        participant_id=participant_id,
        phase_index=phase_index,
        phase_id=planned.phase.id,
        kind=TRAJECTORY_KIND[planned.phase.kind],
        conditions=list(planned.conditions),
        slot=slot,
        attempt=attempt,
        initial_state=state,
        initial_state_seed=seed,
        session_id=session_id,
    )
    session.add(traj)
    try:
        session.flush()
    except IntegrityError as exc:
        raise Conflict("another request started this trajectory at the same time; retry") from exc
    _touch(participant)
    return _info(session, traj)


def _parse_state(value: str | Mapping[str, Any]) -> str:
    if isinstance(value, str):
        try:
            parsed = json.loads(value)
        except ValueError as exc:
            raise InvalidInput(f"state is not valid JSON: {exc}") from exc
    elif isinstance(value, Mapping):
        parsed = dict(value)
    else:
        raise InvalidInput("state must be a JSON object")
    if not isinstance(parsed, dict):
        raise InvalidInput("state must be a JSON object")
    return canonical_json(parsed)


@dataclass(frozen=True)
class _CleanStep:
    t: int
    state: str
    control: tuple[float, float]
    driver: Driver
    raw_input: dict[str, Any] | None
    client_time: float | None
    server_time: dt.datetime | None
    digest: str


def _clean_step(step: StepIn, horizon: int) -> _CleanStep:
    if isinstance(step.t, bool) or not isinstance(step.t, int):
        raise InvalidInput("t must be an integer")
    if step.t < 0 or step.t > horizon:
        raise InvalidInput(f"t={step.t} is outside [0, {horizon}]")
    state = _parse_state(step.state)
    control = _control_pair(step.control, f"step {step.t} control")
    try:
        driver = Driver(step.driver)
    except ValueError as exc:
        raise InvalidInput(f"driver must be 'human' or 'robot', got {step.driver!r}") from exc
    raw = json.loads(canonical_json(dict(step.raw_input))) if step.raw_input is not None else None
    client_time = step.client_time
    if client_time is not None and (
        isinstance(client_time, bool)
        or not isinstance(client_time, int | float)
        or not math.isfinite(client_time)
    ):
        raise InvalidInput("client_time must be a finite number")
    digest = sha256_hex(canonical_json([state, control[0], control[1], driver.value, raw]))
    return _CleanStep(
        step.t,
        state,
        control,
        driver,
        raw,
        None if client_time is None else float(client_time),
        step.server_time,
        digest,
    )


def record_steps(session: Session, trajectory_id: int, steps: Sequence[StepIn]) -> StepsAck:
    """Store a batch of steps in the caller's transaction; returns the highest stored t.

    Steps must continue the trajectory without gaps. Steps already stored with the same
    payload are counted as duplicates; the same t with a different payload is refused.
    """
    traj = repo.get_trajectory(session, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    participant = _participant(session, traj.participant_id)
    study = repo.get_study(session, participant.study_id)
    assert study is not None  # the foreign key guarantees it
    horizon = study_protocol(study).settings.horizon
    cleaned = [_clean_step(s, horizon) for s in steps]
    for a, b in itertools.pairwise(cleaned):
        if b.t != a.t + 1:
            raise InvalidInput("steps in a batch must have consecutive t")
    top = repo.max_step_t(session, trajectory_id)
    top = -1 if top is None else top
    old = [c for c in cleaned if c.t <= top]
    new = [c for c in cleaned if c.t > top]
    duplicates = 0
    if old:
        stored = {s.t: s for s in repo.steps_between(session, trajectory_id, old[0].t, old[-1].t)}
        for c in old:
            existing = stored.get(c.t)
            if existing is None or existing.payload_sha256 != c.digest:
                raise Conflict(
                    f"step t={c.t} of trajectory {trajectory_id} was already stored with a "
                    "different payload"
                )
            duplicates += 1
    if new:
        if traj.status != TrajectoryStatus.RECORDING:
            raise Conflict(f"trajectory {trajectory_id} is {traj.status.value}; no more steps")
        _require_active(participant)
        if new[0].t != top + 1:
            raise Conflict(
                f"step t={new[0].t} would leave a gap: trajectory {trajectory_id} continues at "
                f"t={top + 1}"
            )
        expected = Driver.HUMAN if traj.kind in HUMAN_DRIVEN else Driver.ROBOT
        if any(c.driver != expected for c in new) and traj.kind in HUMAN_DRIVEN:
            raise InvalidInput(f"a {traj.kind.value} trajectory is driven by the human")
        now = utcnow()
        session.add_all(
            [
                Step(
                    trajectory_id=trajectory_id,
                    t=c.t,
                    state=c.state,
                    control_rotation=c.control[0],
                    control_extension=c.control[1],
                    raw_input=c.raw_input,
                    driver=c.driver,
                    client_time=c.client_time,
                    server_time=c.server_time or now,
                    recorded_at=now,
                    payload_sha256=c.digest,
                )
                for c in new
            ]
        )
        try:
            session.flush()
        except IntegrityError as exc:
            raise Conflict(
                "a concurrent write stored these steps first; resend to compare"
            ) from exc
        top = new[-1].t
        participant.last_activity_at = now
    return StepsAck(trajectory_id, top, len(new), duplicates)


def record_step(session: Session, trajectory_id: int, step: StepIn) -> StepsAck:
    return record_steps(session, trajectory_id, [step])


def finish_trajectory(session: Session, trajectory_id: int, *, success: bool) -> FinishResult:
    """Close a teleoperated trajectory; it fills its slot unless a redo is on offer."""
    traj = repo.get_trajectory(session, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    if not isinstance(success, bool):
        raise InvalidInput("success must be true or false")
    if traj.kind not in HUMAN_DRIVEN:
        raise InvalidInput(f"a {traj.kind.value} trajectory is not finished by the participant")
    if traj.status == TrajectoryStatus.COMPLETE:
        if traj.success != success:
            raise Conflict(
                f"trajectory {trajectory_id} was already finished with success={traj.success}"
            )
        return _finish_result(traj, duplicate=True)
    if traj.status == TrajectoryStatus.INCOMPLETE:
        raise Conflict(f"trajectory {trajectory_id} was interrupted ({traj.discard_reason})")
    participant = _participant(session, traj.participant_id)
    ctx = _ctx(session, participant)
    planned = _require_phase(ctx, traj.phase_index, TELEOP_PHASES)
    if repo.step_count(session, trajectory_id) == 0:
        raise InvalidInput("a trajectory needs at least one step")
    traj.status = TrajectoryStatus.COMPLETE
    traj.success = success
    traj.finished_at = utcnow()
    settings = ctx.protocol.settings
    finished_attempts = sum(
        1
        for t in repo.phase_trajectories(session, participant.id, traj.phase_index)
        if t.slot == traj.slot and t.status == TrajectoryStatus.COMPLETE
    )
    redo_possible = (
        not success
        and isinstance(planned.phase, HcDemosPhase)
        and settings.allow_hc_redo
        and finished_attempts < settings.max_hc_attempts
    )
    if not redo_possible:
        _accept(session, ctx, planned, traj)
    session.flush()
    _touch(participant)
    return _finish_result(traj, duplicate=False)


def _finish_result(traj: Trajectory, *, duplicate: bool) -> FinishResult:
    awaiting = (
        traj.status == TrajectoryStatus.COMPLETE
        and not traj.accepted
        and traj.discard_reason is None
    )
    return FinishResult(traj.id, traj.status.value, traj.success, traj.kept, awaiting, duplicate)


def decide_trajectory(session: Session, trajectory_id: int, *, redo: bool) -> FinishResult:
    """After an unsuccessful demo: redo it (discarded, kept in the store) or keep it."""
    traj = repo.get_trajectory(session, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    if traj.accepted or traj.discard_reason == "redone":
        if traj.accepted == (not redo):
            return _finish_result(traj, duplicate=True)
        raise Conflict(f"trajectory {trajectory_id} was already decided")
    if traj.status != TrajectoryStatus.COMPLETE:
        raise Conflict(f"trajectory {trajectory_id} is {traj.status.value}")
    participant = _participant(session, traj.participant_id)
    ctx = _ctx(session, participant)
    planned = _require_phase(ctx, traj.phase_index, TELEOP_PHASES)
    if redo:
        traj.kept = False
        traj.discard_reason = "redone"
    else:
        _accept(session, ctx, planned, traj)
    session.flush()
    return _finish_result(traj, duplicate=False)


def _mark_incomplete(traj: Trajectory, reason: str) -> None:
    traj.status = TrajectoryStatus.INCOMPLETE
    traj.kept = False
    traj.discard_reason = reason
    traj.finished_at = utcnow()


def abandon_trajectory(session: Session, trajectory_id: int, reason: str = "abandoned") -> None:
    """Mark a recording trajectory incomplete (its steps stay); the slot is started afresh."""
    traj = repo.get_trajectory(session, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    if traj.status == TrajectoryStatus.RECORDING:
        _mark_incomplete(traj, reason)


def recover_interrupted(session: Session) -> int:
    """At server start-up: every trajectory still recording was cut off by a crash.

    They are marked incomplete (their acknowledged steps stay), so each participant
    restarts that demonstration from its initial state, as a new attempt of the same slot.
    """
    count = 0
    for traj in repo.recording_trajectories(session):
        _mark_incomplete(traj, "interrupted")
        count += 1
    if count:
        audit(session, SYSTEM, "recover.interrupted", trajectories=count)
    session.flush()
    return count


def _accept(session: Session, ctx: _Ctx, planned: PlannedPhase, traj: Trajectory) -> None:
    """The trajectory fills its slot; trigger training and advance as the protocol says."""
    traj.kept = True
    traj.accepted = True
    session.flush()
    if traj.kind in repo.DEMO_KINDS:
        _maybe_train(session, ctx, traj)
    filled = _filled_slots(repo.phase_trajectories(session, ctx.participant.id, planned.index))
    if len(filled) >= _slots(planned.phase, session, ctx, planned):
        _advance(session, ctx)


def _maybe_train(session: Session, ctx: _Ctx, traj: Trajectory) -> None:
    checkpoints = ctx.protocol.training_checkpoints()
    counts = _demo_counts(session, ctx.participant.id)
    targets = [(c, counts[c]) for c in traj.conditions if counts[c] in checkpoints.get(c, ())]
    if targets:
        request_training(session, ctx.participant.id, targets)


def _demo_counts(session: Session, participant_id: int) -> dict[str, int]:
    counts: dict[str, int] = dict.fromkeys(CONDITIONS, 0)
    for t in repo.kept_demos(session, participant_id):
        for c in t.conditions:
            counts[c] += 1
    return counts


# --- robot rollouts and labelling ---------------------------------------------------------


def plan_robot_rollout(session: Session, participant_id: int, phase_index: int) -> RolloutPlan:
    """What the next robot rollout of this phase is (reads only; nothing is written)."""
    participant = _participant(session, participant_id)
    ctx = _ctx(session, participant)
    planned = _require_phase(ctx, phase_index, ROBOT_PHASES)
    phase = planned.phase
    trajectories = repo.phase_trajectories(session, participant_id, phase_index)
    settings = ctx.protocol.settings.model_dump(mode="json")
    for traj in trajectories:
        if (
            traj.status == TrajectoryStatus.COMPLETE
            and not traj.kept
            and traj.discard_reason is None
        ):
            return RolloutPlan(
                participant_id,
                phase_index,
                traj.kind.value,
                traj.slot,
                traj.attempt,
                traj.iteration,
                traj.initial_state,
                traj.initial_state_seed,
                traj.policy_id,
                None,
                None,
                settings,
                existing_trajectory_id=traj.id,
            )
    filled = _filled_slots(trajectories)
    slot = _next_slot(filled)
    if isinstance(phase, WatchRobotPhase) and slot >= phase.n:
        raise Conflict("all robot rollouts of this phase have been shown")
    iteration: int | None = None
    policy: Policy | None = None
    if isinstance(phase, RcIterationsPhase):
        iteration = slot // phase.n
        n = _rc_policy_size(ctx, planned, iteration)
        policy = repo.policy_for(session, participant_id, "rc", n)
        if policy is None:
            raise TrainingPending(f"policy θ_{iteration} ({n} demos) is still being trained")
    attempt = sum(1 for t in trajectories if t.slot == slot)
    state, seed = _initial_state(ctx, phase_index, slot)
    return RolloutPlan(
        participant_id=participant_id,
        phase_index=phase_index,
        kind=TRAJECTORY_KIND[phase.kind].value,
        slot=slot,
        attempt=attempt,
        iteration=iteration,
        initial_state=state,
        initial_state_seed=seed,
        policy_id=policy.id if policy else None,
        policy_path=policy.weights_path if policy else None,
        policy_preset=policy.preset if policy else None,
        settings=settings,
    )


def execute_rollout(plan: RolloutPlan, runtime: RolloutRuntime) -> RolloutResult:
    """Run the rollout a plan describes (no database access: keep it out of transactions)."""
    return runtime.run(plan)


def store_robot_rollout(
    session: Session, plan: RolloutPlan, result: RolloutResult
) -> TrajectoryInfo:
    """Store a robot rollout in one transaction (all its steps, complete)."""
    if plan.existing_trajectory_id is not None:
        traj = repo.get_trajectory(session, plan.existing_trajectory_id)
        if traj is None:  # pragma: no cover
            raise NotFound(f"trajectory {plan.existing_trajectory_id} does not exist")
        return _info(session, traj)
    participant = _participant(session, plan.participant_id)
    ctx = _ctx(session, participant)
    planned = _require_phase(ctx, plan.phase_index, ROBOT_PHASES)
    for traj in repo.phase_trajectories(session, plan.participant_id, plan.phase_index):
        if traj.slot == plan.slot and traj.attempt == plan.attempt:
            return _info(session, traj)  # a concurrent request stored it first
    if not result.states or len(result.states) != len(result.controls):
        raise InvalidInput("a rollout needs as many states as controls, at least one")
    kind = TrajectoryKind(plan.kind)
    traj = Trajectory(
        participant_id=plan.participant_id,
        phase_index=plan.phase_index,
        phase_id=planned.phase.id,
        kind=kind,
        conditions=list(planned.conditions),
        iteration=plan.iteration,
        slot=plan.slot,
        attempt=plan.attempt,
        initial_state=plan.initial_state,
        initial_state_seed=plan.initial_state_seed,
        policy_id=plan.policy_id,
        status=TrajectoryStatus.RECORDING,
        success=result.success,
    )
    session.add(traj)
    session.flush()
    record_steps(
        session,
        traj.id,
        [
            StepIn(t=i, state=s, control=c, driver=Driver.ROBOT.value)
            for i, (s, c) in enumerate(zip(result.states, result.controls, strict=True))
        ],
    )
    traj.status = TrajectoryStatus.COMPLETE
    traj.finished_at = utcnow()
    if kind == TrajectoryKind.WATCH_ROBOT:
        traj.kept = True
        traj.accepted = True
    session.flush()
    return _info(session, traj)


def start_robot_rollout(
    session: Session, participant_id: int, phase_index: int, runtime: RolloutRuntime
) -> TrajectoryInfo:
    """Plan, run and store the next robot rollout in one session (simple callers)."""
    plan = plan_robot_rollout(session, participant_id, phase_index)
    if plan.existing_trajectory_id is not None:
        traj = repo.get_trajectory(session, plan.existing_trajectory_id)
        assert traj is not None
        return _info(session, traj)
    return store_robot_rollout(session, plan, execute_rollout(plan, runtime))


def _relabel_sources(
    session: Session, ctx: _Ctx, phase: ConsistencyRelabelPhase
) -> list[Trajectory]:
    source = next(p for p in ctx.plan if p.phase.id == phase.source)
    return [t for t in repo.phase_trajectories(session, ctx.participant.id, source.index) if t.kept]


def start_relabel(session: Session, participant_id: int, phase_index: int) -> TrajectoryInfo:
    """The next own teleoperated demo to relabel, copied into a consistency_relabel trajectory."""
    participant = _participant(session, participant_id)
    ctx = _ctx(session, participant)
    planned = _require_phase(ctx, phase_index, (ConsistencyRelabelPhase,))
    assert isinstance(planned.phase, ConsistencyRelabelPhase)
    trajectories = repo.phase_trajectories(session, participant_id, phase_index)
    for traj in trajectories:
        if traj.status == TrajectoryStatus.COMPLETE and not traj.kept:
            return _info(session, traj)
    sources = _relabel_sources(session, ctx, planned.phase)
    slot = _next_slot(_filled_slots(trajectories))
    source = sources[slot]
    traj = Trajectory(
        participant_id=participant_id,
        phase_index=phase_index,
        phase_id=planned.phase.id,
        kind=TrajectoryKind.CONSISTENCY_RELABEL,
        conditions=[],
        slot=slot,
        attempt=0,
        initial_state=source.initial_state,
        initial_state_seed=source.initial_state_seed,
        source_trajectory_id=source.id,
        status=TrajectoryStatus.COMPLETE,
        success=source.success,
        finished_at=utcnow(),
    )
    session.add(traj)
    session.flush()
    session.add_all(
        [
            Step(
                trajectory_id=traj.id,
                t=s.t,
                state=s.state,
                control_rotation=s.control_rotation,
                control_extension=s.control_extension,
                raw_input=None,
                driver=s.driver,
                client_time=None,
                server_time=s.server_time,
                payload_sha256=s.payload_sha256,
            )
            for s in repo.trajectory_steps(session, source.id)
        ]
    )
    session.flush()
    return _info(session, traj)


def record_label(
    session: Session,
    trajectory_id: int,
    t: int,
    rotation: float,
    extension: float,
    *,
    revision: int = 1,
    client_time: float | None = None,
) -> LabelAck:
    """Store revision `revision` of the label of step `t` (1 = first label, 2 = first edit…).

    Resending a stored revision with the same correction is a duplicate; a different
    correction under a stored revision, or a revision that skips one, is a conflict.
    """
    traj = repo.get_trajectory(session, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    if traj.kind not in LABELLABLE:
        raise InvalidInput(f"a {traj.kind.value} trajectory is not labelled")
    if isinstance(t, bool) or not isinstance(t, int):
        raise InvalidInput("t must be an integer")
    if isinstance(revision, bool) or not isinstance(revision, int) or revision < 1:
        raise InvalidInput("revision must be an integer ≥ 1")
    control = _control_pair((rotation, extension), "label")
    if client_time is not None and (
        isinstance(client_time, bool)
        or not isinstance(client_time, int | float)
        or not math.isfinite(client_time)
    ):
        raise InvalidInput("client_time must be a finite number")
    digest = sha256_hex(canonical_json([control[0], control[1]]))
    versions = repo.label_versions(session, trajectory_id, t)
    if revision <= len(versions):
        if versions[revision - 1].payload_sha256 != digest:
            raise Conflict(
                f"label revision {revision} of step t={t} was already stored with a different value"
            )
        return LabelAck(trajectory_id, t, revision, duplicate=True)
    if revision != len(versions) + 1:
        raise Conflict(
            f"step t={t} has {len(versions)} label revision(s); next is {len(versions) + 1}"
        )
    participant = _participant(session, traj.participant_id)
    ctx = _ctx(session, participant)
    _require_phase(ctx, traj.phase_index, LABEL_PHASES)
    if traj.status != TrajectoryStatus.COMPLETE or traj.kept or traj.discard_reason is not None:
        raise Conflict(f"trajectory {trajectory_id} is not open for labelling")
    step = repo.step_at(session, trajectory_id, t)
    if step is None:
        raise NotFound(f"trajectory {trajectory_id} has no step t={t}")
    session.add(
        Label(
            trajectory_id=trajectory_id,
            step_id=step.id,
            t=t,
            revision=revision,
            rotation=control[0],
            extension=control[1],
            client_time=None if client_time is None else float(client_time),
            payload_sha256=digest,
        )
    )
    try:
        session.flush()
    except IntegrityError as exc:
        raise Conflict("a concurrent request stored this label revision first; resend") from exc
    _touch(participant)
    return LabelAck(trajectory_id, t, revision, duplicate=False)


def finish_labelling(session: Session, trajectory_id: int) -> FinishResult:
    """Close a labelled rollout once the protocol's labelling rule is met."""
    traj = repo.get_trajectory(session, trajectory_id)
    if traj is None:
        raise NotFound(f"trajectory {trajectory_id} does not exist")
    if traj.kind not in LABELLABLE:
        raise InvalidInput(f"a {traj.kind.value} trajectory is not labelled")
    if traj.kept:
        return _finish_result(traj, duplicate=True)
    participant = _participant(session, traj.participant_id)
    ctx = _ctx(session, participant)
    planned = _require_phase(ctx, traj.phase_index, LABEL_PHASES)
    steps = repo.step_count(session, trajectory_id)
    labelled = repo.labelled_step_count(session, trajectory_id)
    needed = math.ceil(ctx.protocol.settings.labelling.min_fraction * steps - 1e-9)
    if labelled < needed:
        raise Conflict(f"label at least {needed} of {steps} steps first ({labelled} so far)")
    traj.labelled_at = utcnow()
    _accept(session, ctx, planned, traj)
    session.flush()
    return _finish_result(traj, duplicate=False)


# --- training requests --------------------------------------------------------------------


def dataset_for(
    session: Session, participant_id: int, condition: str, n_demos: int
) -> list[Trajectory]:
    """The first `n_demos` kept demonstrations feeding `condition`, in collection order."""
    demos = [t for t in repo.kept_demos(session, participant_id) if condition in t.conditions]
    if len(demos) < n_demos:
        raise InvalidInput(
            f"participant {participant_id} has {len(demos)} {condition} demos, not {n_demos}"
        )
    return demos[:n_demos]


def request_training(
    session: Session, participant_id: int, targets: Sequence[tuple[str, int]]
) -> list[Job]:
    """Ask for policies (condition, n_demos); identical datasets share one training job.

    Idempotent: a policy that exists, or a job already queued for the same dataset, is
    reused. A job already done for the same dataset yields the policy row at once.
    """
    from lfd_study.study import jobs as jobqueue

    participant = _participant(session, participant_id)
    ctx = _ctx(session, participant)
    checkpoints = ctx.protocol.training_checkpoints()
    evaluate_at = ctx.protocol.evaluation_points()
    preset = ctx.protocol.settings.policy_preset
    by_dataset: dict[str, tuple[list[int], list[dict[str, Any]]]] = {}
    for condition, n in targets:
        if condition not in CONDITIONS:
            raise InvalidInput(f"unknown condition {condition!r}")
        if repo.policy_for(session, participant_id, condition, n) is not None:
            continue
        ids = [t.id for t in dataset_for(session, participant_id, condition, n)]
        sha = sha256_hex(canonical_json({"trajectories": ids, "preset": preset}))
        points = checkpoints.get(condition, ())
        iteration = points.index(n) if n in points else len(points)
        target = {
            "condition": condition,
            "n_demos": n,
            "iteration": iteration,
            "evaluate": n in evaluate_at.get(condition, ()),
        }
        by_dataset.setdefault(sha, (ids, []))[1].append(target)
    out: list[Job] = []
    for sha, (ids, wanted) in by_dataset.items():
        job = jobqueue.enqueue_training(
            session,
            study_id=ctx.study.id,
            participant_id=participant_id,
            dataset_sha256=sha,
            trajectory_ids=ids,
            preset=preset,
            seed=ctx.study.seed * 1000 + participant.enrol_seq,
            targets=wanted,
        )
        out.append(job)
    return out


def _ensure_final_trainings(session: Session, ctx: _Ctx, phase: TrainEvaluatePhase) -> None:
    targets = [
        (c, n)
        for c in phase.conditions
        for n in phase.at_demos
        if repo.policy_for(session, ctx.participant.id, c, n) is None
    ]
    if targets:
        request_training(session, ctx.participant.id, targets)


def _final_evaluations_done(session: Session, ctx: _Ctx, phase: TrainEvaluatePhase) -> bool:
    from lfd_study.study.jobs import EVALUATION_SET_SIZE

    for c in phase.conditions:
        for n in phase.at_demos:
            policy = repo.policy_for(session, ctx.participant.id, c, n)
            if policy is None or repo.evaluation_count(session, policy.id) < EVALUATION_SET_SIZE:
                return False
    return True


def on_evaluations_recorded(session: Session, participant_id: int) -> None:
    """Called by the worker: a participant waiting in train_evaluate may now be done."""
    participant = _participant(session, participant_id)
    if participant.status != ParticipantStatus.ACTIVE:
        return
    ctx = _ctx(session, participant)
    planned = ctx.current
    if (
        planned is not None
        and isinstance(planned.phase, TrainEvaluatePhase)
        and _final_evaluations_done(session, ctx, planned.phase)
    ):
        _advance(session, ctx)


# --- status -------------------------------------------------------------------------------


def study_status(session: Session, study_id: int) -> StudyStatus:
    study = get_study(session, study_id)
    summaries: list[ParticipantSummary] = []
    order_counts: dict[str, int] = {}
    jobs: dict[str, int] = {}
    for participant in repo.participants_of(session, study_id):
        ctx = _ctx(session, participant)
        key = " → ".join(ctx.order) or "-"
        order_counts[key] = order_counts.get(key, 0) + 1
        policies = repo.participant_policies(session, participant.id)
        evaluated = sum(1 for p in policies if repo.evaluation_count(session, p.id) > 0)
        current = ctx.current
        summaries.append(
            ParticipantSummary(
                participant_id=participant.id,
                code=participant.code,
                status=participant.status.value,
                block_order=ctx.order,
                phase_index=participant.phase_index,
                phase_id=current.phase.id if current else None,
                demos=_demo_counts(session, participant.id),
                policies=len(policies),
                evaluations_complete=evaluated,
            )
        )
        for job in repo.participant_jobs(session, participant.id):
            jobs[job.status.value] = jobs.get(job.status.value, 0) + 1
    return StudyStatus(
        study_id=study.id,
        name=study.name,
        protocol=study.protocol_name,
        protocol_sha256=study.protocol_sha256,
        participants=summaries,
        order_counts=order_counts,
        jobs=jobs,
    )


__all__ = [
    "Enrolment",
    "Evaluation",
    "FinishResult",
    "JobKind",
    "JobStatus",
    "LabelAck",
    "OpenedSession",
    "RolloutPlan",
    "RolloutResult",
    "StepIn",
    "StepsAck",
    "Task",
    "TrainingPending",
    "TrajectoryInfo",
    "WriteAck",
]
