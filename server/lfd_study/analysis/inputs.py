"""Plain, database-free inputs of the analysis.

The analysis reads a study through these frozen dataclasses only, so that every number in
the report can be computed — and tested — on generated data, and the database loader is
the single place that knows how the store lays its rows out. Controls are kept in the
policy's normalised units ([-1, 1]², rotation then extension) and converted to physical
units by `ControlScale` where a table reports them, exactly as the policies see them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Union

import numpy as np
import numpy.typing as npt

Condition = Literal["HC", "RC", "HG"]
#: The paper's pair, which every HC-vs-RC table and test compares.
CONDITIONS: tuple[Condition, Condition] = ("HC", "RC")
#: Every condition a study may run (HG: human-gated interventions, `three_conditions.py`).
ALL_CONDITIONS: tuple[Condition, ...] = ("HC", "RC", "HG")

FloatArray = npt.NDArray[np.float64]


_HasParticipant = Union[
    "SuccessRecord",
    "TrialOutcome",
    "SurrogateLossRecord",
    "GripperPath",
    "QuestionnaireAnswer",
    "InterventionRecord",
    "LatencySample",
]


def _check_condition(condition: str) -> None:
    if condition not in ALL_CONDITIONS:
        raise ValueError(f"condition must be one of {ALL_CONDITIONS}, got {condition!r}")


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")


@dataclass(frozen=True)
class ControlScale:
    """Physical size of one normalised control unit (the paper's ±1.5°, ±1 cm per step).

    Kept here rather than imported from the simulator so that the analysis of a stored study
    uses the bounds the study *ran with* (the loader reads them from the protocol snapshot),
    not whatever the simulator's defaults are today.
    """

    rotation_deg: float = 1.5
    extension_cm: float = 1.0

    def __post_init__(self) -> None:
        for name in ("rotation_deg", "extension_cm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")

    @property
    def rotation_rad(self) -> float:
        """Radians per normalised rotation unit."""
        return math.radians(self.rotation_deg)

    @property
    def extension_mm(self) -> float:
        """Millimetres per normalised extension unit."""
        return self.extension_cm * 10.0


@dataclass(frozen=True)
class SuccessRecord:
    """Success rate of one participant's policy trained on `n_demos` demonstrations.

    `n_trials` is the number of held-out initial states it was evaluated on (30 in the
    paper); it is carried so the report can say what a rate is a fraction of.
    """

    participant: str
    condition: Condition
    n_demos: int
    success_rate: float
    n_trials: int = 0

    def __post_init__(self) -> None:
        _check_condition(self.condition)
        _check_finite("success_rate", self.success_rate)
        if not 0.0 <= self.success_rate <= 1.0:
            raise ValueError(f"success_rate must lie in [0, 1], got {self.success_rate}")
        if self.n_demos < 0 or self.n_trials < 0:
            raise ValueError("n_demos and n_trials must be non-negative")


@dataclass(frozen=True)
class TrialOutcome:
    """One held-out trial: did the policy of `participant` at `n_demos` singulate `state`?

    The per-trial outcomes behind a `SuccessRecord`; the mixed-effects model needs them,
    since it models which states are hard for everyone.
    """

    participant: str
    condition: Condition
    n_demos: int
    state: int
    success: bool

    def __post_init__(self) -> None:
        _check_condition(self.condition)


@dataclass(frozen=True)
class SurrogateLossRecord:
    """Mean absolute control error of one participant's policy on held-out demonstrations.

    In the physical units of the paper's Table I: translation (arm extension) in mm,
    rotation in rad. Mean *absolute* error is meant (not the training loss 0.5·(ŷ−y)²),
    because only it has the units the table reports; `from_normalised` converts an error
    measured in normalised control units.
    """

    participant: str
    condition: Condition
    translation_mm: float
    rotation_rad: float
    n_demos: int = 0

    def __post_init__(self) -> None:
        _check_condition(self.condition)
        for name in ("translation_mm", "rotation_rad"):
            value = getattr(self, name)
            _check_finite(name, value)
            if value < 0:
                raise ValueError(f"{name} must be non-negative, got {value}")

    @classmethod
    def from_normalised(
        cls,
        participant: str,
        condition: Condition,
        *,
        extension_error: float,
        rotation_error: float,
        scale: ControlScale,
        n_demos: int = 0,
    ) -> SurrogateLossRecord:
        """Build from mean absolute errors in normalised control units."""
        return cls(
            participant,
            condition,
            translation_mm=extension_error * scale.extension_mm,
            rotation_rad=rotation_error * scale.rotation_rad,
            n_demos=n_demos,
        )


@dataclass(frozen=True)
class ConsistencyFrame:
    """One frame a participant both teleoperated and later labelled retroactively.

    Both controls are normalised (rotation, extension) as the participant gave them.
    """

    participant: str
    trajectory: str
    t: int
    teleop_rotation: float
    teleop_extension: float
    retro_rotation: float
    retro_extension: float
    #: How long after the frame was shown the retroactive label was given (ms), if known.
    delay_ms: float | None = None

    def __post_init__(self) -> None:
        for name in ("teleop_rotation", "teleop_extension", "retro_rotation", "retro_extension"):
            _check_finite(name, getattr(self, name))


@dataclass(frozen=True)
class InterventionRecord:
    """One HG rollout: how many of its steps the participant drove, in which take-overs."""

    participant: str
    iteration: int
    trajectory: str
    steps: int
    human_steps: int
    #: Lengths (steps) of its maximal runs of participant-driven steps, in order.
    takeovers: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.steps < 0 or not 0 <= self.human_steps <= self.steps:
            raise ValueError("need 0 ≤ human_steps ≤ steps")
        if sum(self.takeovers) != self.human_steps:
            raise ValueError("take-over lengths must add up to the human-driven steps")


@dataclass(frozen=True)
class LatencySample:
    """The round trip (ms) the browser measured for one human-driven step."""

    participant: str
    condition: Condition
    round_trip_ms: float

    def __post_init__(self) -> None:
        _check_condition(self.condition)
        _check_finite("round_trip_ms", self.round_trip_ms)
        if self.round_trip_ms < 0:
            raise ValueError("round_trip_ms must be non-negative")


@dataclass(frozen=True)
class GripperPath:
    """The gripper tip's path (cm, table frame) over one trajectory.

    `initial_state` names the initial state it started from, so that paths of different
    participants and conditions on the same state can be overlaid (the paper's Fig. 1).
    """

    participant: str
    condition: Condition
    trajectory: str
    initial_state: str
    xy_cm: FloatArray = field(repr=False)
    success: bool | None = None

    def __post_init__(self) -> None:
        _check_condition(self.condition)
        xy = np.asarray(self.xy_cm, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 1:
            raise ValueError(f"xy_cm must have shape (T, 2) with T >= 1, got {xy.shape}")
        if not np.all(np.isfinite(xy)):
            raise ValueError("xy_cm must be finite")
        xy.setflags(write=False)
        object.__setattr__(self, "xy_cm", xy)


@dataclass(frozen=True)
class QuestionnaireAnswer:
    """One answer to one item, given after the block of `condition`.

    `instrument` groups items into one chart (e.g. "nasa_tlx", "likert"); `scale_max` is
    the top of the item's scale, so charts of different instruments keep honest axes.
    """

    participant: str
    condition: Condition
    instrument: str
    item: str
    value: float
    scale_min: float = 0.0
    scale_max: float = 100.0

    def __post_init__(self) -> None:
        _check_condition(self.condition)
        _check_finite("value", self.value)
        if not self.scale_min <= self.value <= self.scale_max:
            raise ValueError(
                f"{self.instrument}/{self.item}: value {self.value} outside "
                f"[{self.scale_min}, {self.scale_max}]"
            )


@dataclass(frozen=True)
class AnalysisInput:
    """Everything the report is computed from, for one study.

    `excluded` lists participants left out (e.g. withdrawn), so the report can say so; the
    loader has already dropped their rows from every other field. The paper ran its
    consistency study on other sessions (5 of the participants, afterwards), so
    consistency frames may come from `consistency_participants` as well.
    """

    study: str
    participants: tuple[str, ...]
    success: tuple[SuccessRecord, ...] = ()
    trials: tuple[TrialOutcome, ...] = ()
    surrogate_loss: tuple[SurrogateLossRecord, ...] = ()
    consistency: tuple[ConsistencyFrame, ...] = ()
    gripper_paths: tuple[GripperPath, ...] = ()
    questionnaire: tuple[QuestionnaireAnswer, ...] = ()
    excluded: tuple[str, ...] = ()
    #: Why each excluded participant is left out (`analysis.exclusions`).
    exclusion_reasons: Mapping[str, str] = field(default_factory=dict)
    consistency_participants: tuple[str, ...] = ()
    control_scale: ControlScale = ControlScale()
    #: Supervisor / best constant / random success on the same held-out states
    #: (`learning.baselines.Baselines.summary()`), when they have been computed.
    baselines: Mapping[str, Any] | None = None
    #: HG rollouts' take-overs, and human steps' round trips (latency as a covariate).
    interventions: tuple[InterventionRecord, ...] = ()
    latency: tuple[LatencySample, ...] = ()
    #: A participant whose round-trip p95 exceeds this is flagged (the protocol's).
    latency_flag_ms: float = 250.0

    def __post_init__(self) -> None:
        known = set(self.participants)
        if len(known) != len(self.participants):
            raise ValueError("participants must be unique")
        if known & set(self.excluded):
            raise ValueError("a participant cannot be both included and excluded")
        records: list[_HasParticipant] = [
            *self.success,
            *self.trials,
            *self.surrogate_loss,
            *self.gripper_paths,
            *self.questionnaire,
            *self.interventions,
            *self.latency,
        ]
        for record in records:
            if record.participant not in known:
                raise ValueError(
                    f"{type(record).__name__} for unknown participant {record.participant!r}"
                )
        consistency_known = known | set(self.consistency_participants)
        for frame in self.consistency:
            if frame.participant not in consistency_known:
                raise ValueError(f"consistency frame for unknown participant {frame.participant!r}")
