"""Step ingestion: every executed control step, human- or robot-driven, is stored here.

Steps arrive in batches that must continue the trajectory without gaps; a step already
stored with the same payload is a duplicate (a resend after a lost acknowledgement), the
same t with a different payload a conflict. Teleoperation and robot rollouts both store
their steps through :func:`record_steps`.
"""

from __future__ import annotations

import datetime as dt
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from lfd_study.db.models import (
    Driver,
    ParticipantStatus,
    Step,
    TrajectoryStatus,
    utcnow,
)
from lfd_study.sim.state import SceneState
from lfd_study.study.errors import (
    AppError,
    Conflict,
    InvalidInput,
    NotFound,
)
from lfd_study.study.kernel.audit import (
    canonical_json,
    sha256_hex,
)
from lfd_study.study.kernel.context import (
    HUMAN_DRIVEN,
)
from lfd_study.study.kernel.step_rows import insert_step_rows, row_values
from lfd_study.study.kernel.step_targets import StepTarget, read_targets, touch_participants

CONTROL_TOLERANCE = 1e-9


@dataclass(frozen=True)
class StepIn:
    """One executed control step as the server's simulation recorded it.

    ``state`` is the scene *before* the control (a SceneState, its JSON or its dict; the
    server's own steps hand the SceneState, which serialises fastest); ``control``
    is the normalised control actually executed, in [-1, 1]².
    """

    t: int
    state: str | Mapping[str, Any] | SceneState
    control: tuple[float, float]
    driver: str = Driver.HUMAN.value
    raw_input: Mapping[str, Any] | None = None
    client_time: float | None = None
    server_time: dt.datetime | None = None
    timing: StepTiming | None = None


@dataclass(frozen=True)
class StepTiming:
    """A human-driven step's latency (see `db.models.Step`); not part of its payload hash:
    a resend of the same step with other timings is the same step."""

    client_frame_t: int | None = None
    server_received_at: dt.datetime | None = None
    server_step_ms: float | None = None
    server_sent_at: dt.datetime | None = None
    round_trip_ms: float | None = None
    frame_displayed_ms: float | None = None

    def __post_init__(self) -> None:
        for name in ("server_step_ms", "round_trip_ms", "frame_displayed_ms"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
                or value < 0
            ):
                raise InvalidInput(f"{name} must be a finite non-negative number")
        frame = self.client_frame_t
        if frame is not None and (isinstance(frame, bool) or not isinstance(frame, int)):
            raise InvalidInput("client_frame_t must be an integer")


NO_TIMING = StepTiming()


class StepLike(Protocol):
    """What :func:`clean_steps` reads of a step: a `StepIn`, or the socket's own record of
    it (`api.ws.records.StepRecord`, the same fields), taken as it is rather than copied."""

    @property
    def t(self) -> int: ...
    @property
    def state(self) -> str | Mapping[str, Any] | SceneState: ...
    @property
    def control(self) -> tuple[float, float]: ...
    @property
    def driver(self) -> str: ...
    @property
    def raw_input(self) -> Mapping[str, Any] | None: ...
    @property
    def client_time(self) -> float | None: ...
    @property
    def server_time(self) -> dt.datetime | None: ...
    @property
    def timing(self) -> StepTiming | None: ...


@dataclass(frozen=True)
class StepsAck:
    trajectory_id: int
    highest_t: int  # highest t stored for the trajectory (-1 when none)
    inserted: int
    duplicates: int


def finite_control(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidInput(f"{name} must be a number, got {type(value).__name__}")
    x = float(value)
    if not math.isfinite(x):
        raise InvalidInput(f"{name} must be finite, got {x}")
    if abs(x) > 1.0 + CONTROL_TOLERANCE:
        raise InvalidInput(f"{name}={x} is outside the normalised control bounds [-1, 1]")
    return max(-1.0, min(1.0, x))


def control_pair(value: Any, what: str) -> tuple[float, float]:
    if type(value) is tuple and len(value) == 2:
        # The common case, a socket's own pair of floats in bounds (NaN fails the
        # comparisons), without building the error messages' names; the same result.
        rotation, extension = value
        if (
            type(rotation) is float
            and type(extension) is float
            and -1.0 <= rotation <= 1.0
            and -1.0 <= extension <= 1.0
        ):
            return value
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise InvalidInput(f"{what} must be a pair (rotation, extension)")
    return finite_control(f"{what}.rotation", value[0]), finite_control(
        f"{what}.extension", value[1]
    )


def _parse_state(value: str | Mapping[str, Any] | SceneState) -> tuple[str, str]:
    """The state's canonical JSON, and that text as a JSON string (what the digest hashes)."""
    if isinstance(value, SceneState):
        # The server's own simulation: its encoder writes canonical_json's bytes directly,
        # and its text holds fixed keys and numbers only, so quoting it escapes the quotes
        # and nothing else (a test compares it with json.dumps).
        try:
            text = value.to_canonical_json()
        except ValueError as exc:
            raise InvalidInput(f"state is not JSON without NaN/Infinity: {exc}") from exc
        return text, '"' + text.replace('"', '\\"') + '"'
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
    text = canonical_json(parsed)
    return text, json.dumps(text)


class CleanStep(NamedTuple):
    """A step checked and serialised (:func:`clean_steps`), ready for :func:`store_step_batches`.

    A named tuple, not a frozen dataclass: one is built per stored step, and a frozen
    dataclass's ``__init__`` sets each field through ``object.__setattr__``."""

    t: int
    state: str
    control: tuple[float, float]
    driver: Driver
    #: The raw input's canonical JSON (what the digest hashes and the column stores).
    raw_input: str | None
    client_time: float | None
    server_time: dt.datetime | None
    timing: StepTiming
    digest: str


def _clean_step(step: StepLike) -> CleanStep:
    if isinstance(step.t, bool) or not isinstance(step.t, int):
        raise InvalidInput("t must be an integer")
    if step.t < 0:
        raise InvalidInput(f"t={step.t} is outside [0, horizon]")
    state, quoted_state = _parse_state(step.state)
    control = control_pair(step.control, f"step {step.t} control")
    try:
        driver = Driver(step.driver)
    except ValueError as exc:
        raise InvalidInput(f"driver must be 'human' or 'robot', got {step.driver!r}") from exc
    # Stored as the text the digest hashes: parsing it back for the JSON column to encode
    # again cost a tenth of the write path (issue 14); the values are the same.
    raw_text = canonical_json(dict(step.raw_input)) if step.raw_input is not None else None
    client_time = step.client_time
    if client_time is not None and (
        isinstance(client_time, bool)
        or not isinstance(client_time, int | float)
        or not math.isfinite(client_time)
    ):
        raise InvalidInput("client_time must be a finite number")
    digest = step_digest(quoted_state, control, driver, raw_text)
    return CleanStep(
        step.t,
        state,
        control,
        driver,
        raw_text,
        None if client_time is None else float(client_time),
        step.server_time,
        step.timing or NO_TIMING,
        digest,
    )


def step_digest(
    quoted_state: str, control: tuple[float, float], driver: Driver, raw_text: str | None
) -> str:
    """A step's payload digest: sha256 of ``canonical_json([state, rotation, extension,
    driver, raw_input])``, composed from the parts already serialised (the state's text as a
    JSON string, ``json.dumps(state)``, and the raw input's canonical JSON) rather than
    encoding them again; the same bytes, since the controls are finite floats and the driver
    a plain word (``tests/study/test_step_digest.py`` compares the two)."""
    rotation, extension = control
    return sha256_hex(
        f"[{quoted_state},{float.__repr__(rotation)},{float.__repr__(extension)},"
        f'"{driver.value}",{"null" if raw_text is None else raw_text}]'
    )


def clean_steps(steps: Sequence[StepLike]) -> list[CleanStep]:
    """Check and serialise a batch (no database: a caller may run it off the writer thread).

    Steps within a batch must have consecutive t.
    """
    cleaned = [_clean_step(s) for s in steps]
    for a, b in itertools.pairwise(cleaned):
        if b.t != a.t + 1:
            raise InvalidInput("steps in a batch must have consecutive t")
    return cleaned


def record_steps(session: Session, trajectory_id: int, steps: Sequence[StepIn]) -> StepsAck:
    """Store a batch of steps in the caller's transaction; returns the highest stored t.

    Steps must continue the trajectory without gaps. Steps already stored with the same
    payload are counted as duplicates; the same t with a different payload is refused.
    """
    outcome = store_step_batches(session, [StepBatch(trajectory_id, clean_steps(steps))])[0]
    if isinstance(outcome, AppError):
        raise outcome
    return outcome


@dataclass(frozen=True)
class StepBatch:
    """One caller's batch for :func:`store_step_batches`, already through :func:`clean_steps`."""

    trajectory_id: int
    steps: Sequence[CleanStep]
    #: The participant who must own the trajectory (a socket's); None when the caller knows.
    owner_id: int | None = None


def store_step_batches(session: Session, batches: Sequence[StepBatch]) -> list[StepsAck | AppError]:
    """Store several batches in the caller's transaction; per batch its ack or its refusal.

    Each batch is checked as if stored alone, in order (a later batch of the same trajectory
    continues an earlier one), against the group's rows read once: the trajectories, their
    participants and studies, and every trajectory's highest stored t in one query. The
    accepted batches' steps then go in one bulk INSERT (executemany), not the unit of work's
    per-object bookkeeping, and not a savepoint per batch: at forty sessions a group commit
    stores ~240 steps, and per-batch queries cost more than the commit's fsync (issue 14).
    """
    group = _Group.load(session, {b.trajectory_id for b in batches})
    outcomes: list[StepsAck | AppError] = []
    accepted: list[tuple[int, StepBatch, list[CleanStep]]] = []
    for batch in batches:
        try:
            ack, new = group.check(session, batch)
        except AppError as exc:
            outcomes.append(exc)
            continue
        if new:
            accepted.append((len(outcomes), batch, new))
        outcomes.append(ack)
    if accepted:
        now = utcnow()
        for i in _insert(session, [(b.trajectory_id, new) for _, b, new in accepted], now):
            outcomes[accepted[i][0]] = Conflict(
                "a concurrent write stored these steps first; resend to compare"
            )
        touched = {
            group.targets[b.trajectory_id].participant_id
            for at, b, _ in accepted
            if not isinstance(outcomes[at], AppError)
        }
        if touched:
            touch_participants(session, touched, now)
    return outcomes


@dataclass
class _Group:
    """A group's rows, read once (`step_targets`), and what its accepted batches added."""

    targets: dict[int, StepTarget]  # by trajectory id
    horizons: dict[int, int]  # by study id
    tops: dict[int, int]  # trajectory id -> highest t stored or accepted (-1: none)
    digests: dict[tuple[int, int], str] = field(default_factory=dict)  # accepted in this group

    @classmethod
    def load(cls, session: Session, trajectory_ids: set[int]) -> _Group:
        targets, tops, horizons = read_targets(session, trajectory_ids)
        return cls(targets, horizons, tops)

    def check(self, session: Session, batch: StepBatch) -> tuple[StepsAck, list[CleanStep]]:
        """The batch's ack and its new steps, or the refusal it would get stored alone."""
        tid = batch.trajectory_id
        traj = self.targets.get(tid)
        if traj is None or batch.owner_id not in (None, traj.participant_id):
            raise NotFound(f"trajectory {tid} does not exist")
        horizon = self.horizons[traj.study_id]
        cleaned = batch.steps
        for c in cleaned:
            if c.t > horizon:
                raise InvalidInput(f"t={c.t} is outside [0, {horizon}]")
        top = self.tops[tid]
        old = [c for c in cleaned if c.t <= top]
        new = [c for c in cleaned if c.t > top]
        if old:
            self._check_duplicates(session, tid, old)
        if new:
            if traj.status != TrajectoryStatus.RECORDING:
                raise Conflict(f"trajectory {tid} is {traj.status.value}; no more steps")
            # A pause stops new input where the page hears of it (the teleop socket executes
            # nothing after); steps executed before that are the participant's and are kept.
            if traj.participant_status not in (ParticipantStatus.ACTIVE, ParticipantStatus.PAUSED):
                raise Conflict(
                    f"participant {traj.participant_code} is {traj.participant_status.value}"
                )
            if new[0].t != top + 1:
                raise Conflict(
                    f"step t={new[0].t} would leave a gap: trajectory {tid} continues at "
                    f"t={top + 1}"
                )
            if traj.kind in HUMAN_DRIVEN and any(c.driver != Driver.HUMAN for c in new):
                raise InvalidInput(f"a {traj.kind.value} trajectory is driven by the human")
            top = new[-1].t
            self.tops[tid] = top
            self.digests.update(((tid, c.t), c.digest) for c in new)
        return StepsAck(tid, top, len(new), len(old)), new

    def _check_duplicates(self, session: Session, tid: int, old: Sequence[CleanStep]) -> None:
        """Steps at or below the top must repeat what is stored (or accepted in this group)."""
        stored = {
            t: digest
            for t, digest in session.execute(
                select(Step.t, Step.payload_sha256).where(
                    Step.trajectory_id == tid, Step.t >= old[0].t, Step.t <= old[-1].t
                )
            )
        }
        for c in old:
            existing = self.digests.get((tid, c.t), stored.get(c.t))
            if existing != c.digest:
                raise Conflict(
                    f"step t={c.t} of trajectory {tid} was already stored with a different payload"
                )


def _insert(
    session: Session, batches: Sequence[tuple[int, Sequence[CleanStep]]], now: dt.datetime
) -> list[int]:
    """Insert the batches' steps in one executemany; the indexes of batches refused.

    A unique-key clash (another process wrote the same steps first) undoes the INSERT to its
    savepoint, then each batch is retried in its own, so only the clashing ones are refused.
    """
    try:
        with session.begin_nested():
            insert_step_rows(session, [row for b in batches for row in _rows(*b, now)])
        return []
    except IntegrityError:
        if len(batches) == 1:
            return [0]
    refused = []
    for i, batch in enumerate(batches):
        try:
            with session.begin_nested():
                insert_step_rows(session, _rows(*batch, now))
        except IntegrityError:
            refused.append(i)
    return refused


def _rows(trajectory_id: int, steps: Sequence[CleanStep], now: dt.datetime) -> list[list[Any]]:
    return [
        row_values(
            trajectory_id,
            c.t,
            c.state,
            c.control,
            c.raw_input,
            c.driver,
            c.client_time,
            c.server_time or now,
            c.timing,
            now,
            c.digest,
        )
        for c in steps
    ]
