"""A synthetic participant of the intervention condition (HG-DAgger, Kelly et al. 2019).

The person watches the robot drive with its policy and holds the take-over button only
when the robot goes wrong. Here "wrong" is what the supervisor (the person's intent) would
do differing from the robot's command by more than `threshold` (Euclidean distance of the
normalised controls, so 2·√2 is the largest possible), and the person reacts
`delay_steps` control steps after first seeing it (the robot keeps driving meanwhile, as
it does while a hand moves to the button). While the person drives, the robot's policy
keeps proposing; the person hands back once those proposals have agreed with their own
intent within `hand_back_threshold` for `recover_steps` consecutive steps (the robot has
recovered), and never before `min_takeover_steps` steps of their own.

While driving, the person's command is the intent through their teleoperation noise
(`hand`, e.g. `supervisors.participants.TeleopModel`'s per-axis SDs as a `LabelNoise`):
the robot executes what the hand gave and that is the step's label; robot-driven steps
carry no label (HG-DAgger trains on the intervention frames only).

`InterventionPolicy` is a `sim.rollout.Policy` over one episode at a time (it remembers
who drives), so every intervention rollout goes through the one rollout loop.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

from lfd_study.sim.rollout import Control, Policy, StatewisePolicy
from lfd_study.sim.state import SceneState
from lfd_study.supervisors.noise import LabelNoise

DriverName = Literal["robot", "human"]


@dataclass(frozen=True)
class InterventionParams:
    """When a synthetic participant takes over and hands back (normalised control units)."""

    threshold: float = 0.6
    delay_steps: int = 3
    hand_back_threshold: float = 0.3
    recover_steps: int = 4
    min_takeover_steps: int = 5

    def __post_init__(self) -> None:
        for name in ("threshold", "hand_back_threshold"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 2.0 * math.sqrt(2.0)):
                raise ValueError(f"{name} must lie in [0, 2·√2], got {value!r}")
        for name in ("delay_steps", "recover_steps", "min_takeover_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be ≥ 0")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> InterventionParams:
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown intervention parameters {sorted(unknown)}")
        return cls(**data)


class InterventionPolicy(StatewisePolicy):
    """The robot's policy, gated by a person who takes over and hands back (one episode).

    After an episode, `drivers[t]` says who chose `controls[t]` and `given[t]` is the
    person's command at a human-driven step (`None` at a robot-driven one, or where the
    hand gave nothing: the robot then stands still, as with teleoperation).
    """

    def __init__(
        self,
        robot: Policy,
        supervisor: Policy,
        params: InterventionParams,
        hand: LabelNoise | None = None,
    ) -> None:
        self.robot = robot
        self.supervisor = supervisor
        self.params = params
        self.hand = hand
        self.reset()

    def reset(self) -> None:
        self.robot.reset()
        self.supervisor.reset()
        self.drivers: list[DriverName] = []
        self.given: list[Control | None] = []
        self._noticed_at: int | None = None
        self._human_since: int | None = None
        self._agreeing = 0

    @property
    def human_driving(self) -> bool:
        return self._human_since is not None

    def select_action(self, state: SceneState) -> Control:
        t = len(self.drivers)
        proposal = np.asarray(self.robot.select_action(state), dtype=np.float64)
        intent = np.asarray(self.supervisor.select_action(state), dtype=np.float64)
        gap = float(np.linalg.norm(intent - proposal))
        p = self.params
        if self._human_since is None:
            if self._noticed_at is None and gap > p.threshold:
                self._noticed_at = t
            if self._noticed_at is not None and t - self._noticed_at >= p.delay_steps:
                self._human_since, self._noticed_at, self._agreeing = t, None, 0
        if self._human_since is None:
            self.drivers.append("robot")
            self.given.append(None)
            return proposal
        given = intent if self.hand is None else self.hand.apply(intent)
        self.drivers.append("human")
        self.given.append(None if given is None else np.clip(given, -1.0, 1.0))
        self._agreeing = self._agreeing + 1 if gap <= p.hand_back_threshold else 0
        if t + 1 - self._human_since >= p.min_takeover_steps and self._agreeing >= p.recover_steps:
            self._human_since = None  # the next step is the robot's again
        return np.zeros(2) if given is None else np.clip(given, -1.0, 1.0)


@dataclass(frozen=True)
class InterventionStats:
    """Per rollout: the share of human-driven steps and the take-overs' lengths (steps)."""

    steps: int
    human_steps: int
    takeovers: tuple[int, ...]

    @property
    def rate(self) -> float:
        return self.human_steps / self.steps if self.steps else 0.0


def intervention_stats(drivers: list[DriverName] | list[str]) -> InterventionStats:
    """Who drove each step, summarised: a take-over is a maximal run of human steps."""
    runs: list[int] = []
    run = 0
    for d in drivers:
        if d == "human":
            run += 1
        elif run:
            runs.append(run)
            run = 0
    if run:
        runs.append(run)
    return InterventionStats(len(drivers), sum(runs), tuple(runs))
