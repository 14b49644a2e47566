"""Synthetic participants a lab can calibrate: the scripted supervisor as a person's intent,
seen through a teleoperation model and a retroactive-labelling model.

Both follow the paper's own noise model, ũ = π̃(x) + ε with zero-mean ε (section III),
per degree of freedom, with the timing a person adds:

* **Teleoperation** (`TeleopModel`): the stick follows the intent after a reaction delay of
  `delay_steps` control steps, u_t = π(x_{t−d}) + ε_t, ε_t ~ N(0, diag(σ_rot², σ_ext²)).
  Before the first reaction the stick is at rest (π := 0 for t < d).
* **Retroactive labels** (`RelabelModel`): a person watching a half-speed replay labels frame
  t with what they meant a replay lag earlier, ũ_t = π(x_{t−l}) + ε_t, and is less steady
  near contact, where the right control changes fastest: ε_t's SD per axis is
  σ·(1 + κ·near(x_t)), near(x) = exp(−gap/`NEAR_SCALE_CM`), gap the distance from the
  gripper to the nearest object. With probability `missing_p` a frame gets no label.

ε is zero-mean. Labels and commands are then clipped to the interface's box [−1, 1]², as
the joystick and the labelling canvas clip a person's input; where the intent is already at
a bound that clip pulls the mean label inside it. That is the interface's doing, not a
shrink factor of the model, and `calibration.label_bias` measures it (the previous
`RetroactiveLabelNoise` also multiplied every label by 0.6–0.9 and turned it by a random
angle, isotropically).

The defaults (`RelabelParams`: SD 0.6 rotation, 2.2 extension, normalised) reproduce the
paper's consistency pair (Pearson 0.60 rotation, 0.22 translation) on the current state
set, v5: 0.61 / 0.22 on the calibration test's 16 × 12 simulated demonstrations. They were
fitted on v2 before (0.42 / 0.9), where the supervisor pushed out at full speed most of
the time; on v5 it retracts towards piles behind the gripper as often, so its labels vary
more and the same noise correlated 0.73 / 0.50. The extension SD exceeds the box: a
retroactive extension label carries little of the intent, which is what the paper's 0.22
says.

`ParticipantParams.draw` makes one participant of a population: each SD is multiplied by a
log-normal factor of log-SD `spread` (median 1), so participants differ as people do, and
the pooled consistency of a simulated study is what the calibration targets.
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import point_polygon_distance, world_vertices
from lfd_study.sim.state import SceneState

FloatArray = npt.NDArray[np.float64]

#: Length scale (cm) of "near contact" for the state-dependent label noise.
NEAR_SCALE_CM = 3.0


def near_contact(state: SceneState, config: WorldConfig) -> float:
    """exp(−gap / NEAR_SCALE_CM): 1 when the gripper touches an object, → 0 far from all."""
    if not state.objects:
        return 0.0
    tip = np.asarray(state.robot.gripper_position, dtype=np.float64)
    gap = min(point_polygon_distance(tip, world_vertices(o)) for o in state.objects)
    return math.exp(-max(0.0, gap - config.gripper_radius_cm) / NEAR_SCALE_CM)


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be finite and non-negative, got {value!r}")


@dataclass(frozen=True)
class TeleopParams:
    """Teleoperation: per-axis SD of the hand's noise (normalised units), reaction delay."""

    rotation_sd: float = 0.1
    extension_sd: float = 0.1
    delay_steps: int = 2

    def __post_init__(self) -> None:
        _positive("rotation_sd", self.rotation_sd)
        _positive("extension_sd", self.extension_sd)
        if self.delay_steps < 0:
            raise ValueError("delay_steps must be ≥ 0")

    @property
    def sd(self) -> FloatArray:
        return np.array([self.rotation_sd, self.extension_sd])


@dataclass(frozen=True)
class RelabelParams:
    """Retroactive labels: per-axis SD far from contact, near-contact gain κ, replay lag,
    and the probability of an unlabelled frame."""

    rotation_sd: float = 0.6
    extension_sd: float = 2.2
    contact_gain: float = 1.0
    lag_steps: int = 2
    missing_p: float = 0.0

    def __post_init__(self) -> None:
        _positive("rotation_sd", self.rotation_sd)
        _positive("extension_sd", self.extension_sd)
        _positive("contact_gain", self.contact_gain)
        if self.lag_steps < 0:
            raise ValueError("lag_steps must be ≥ 0")
        if not 0.0 <= self.missing_p < 1.0:
            raise ValueError("missing_p must lie in [0, 1)")

    @property
    def sd(self) -> FloatArray:
        return np.array([self.rotation_sd, self.extension_sd])


@dataclass(frozen=True)
class ParticipantParams:
    """A population of synthetic participants (or, after `draw`, one of them)."""

    teleop: TeleopParams = field(default_factory=TeleopParams)
    relabel: RelabelParams = field(default_factory=RelabelParams)
    spread: float = 0.2

    def __post_init__(self) -> None:
        _positive("spread", self.spread)

    def draw(self, rng: np.random.Generator) -> ParticipantParams:
        """One participant: every SD times its own log-normal factor (log-SD `spread`)."""
        f = np.exp(rng.normal(0.0, self.spread, size=4)) if self.spread > 0 else np.ones(4)
        t, r = self.teleop, self.relabel
        return ParticipantParams(
            replace(t, rotation_sd=t.rotation_sd * f[0], extension_sd=t.extension_sd * f[1]),
            replace(r, rotation_sd=r.rotation_sd * f[2], extension_sd=r.extension_sd * f[3]),
            spread=0.0,
        )

    def with_teleop_labels(self) -> ParticipantParams:
        """The null participant: relabels exactly as noisily as they teleoperate (the
        teleoperation SDs and timing, no near-contact gain, nothing missing)."""
        t = self.teleop
        same = RelabelParams(t.rotation_sd, t.extension_sd, 0.0, t.delay_steps, 0.0)
        return replace(self, relabel=same)

    def to_json(self) -> dict[str, Any]:
        return {
            "teleop": asdict(self.teleop),
            "relabel": asdict(self.relabel),
            "spread": self.spread,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ParticipantParams:
        """From `to_json`'s form (extra keys, e.g. the calibration's report, are ignored)."""
        return cls(
            TeleopParams(**data["teleop"]),
            RelabelParams(**data["relabel"]),
            float(data.get("spread", 0.0)),
        )

    @classmethod
    def load(cls, path: Path) -> ParticipantParams:
        """Read a file `lfd-study calibrate` wrote (JSON)."""
        return cls.from_json(json.loads(path.read_text(encoding="utf-8"))["params"])


class TeleopModel:
    """A person's stick: the intent `delay_steps` steps late, plus zero-mean noise."""

    def __init__(self, params: TeleopParams, rng: np.random.Generator) -> None:
        self.params, self.rng = params, rng
        self._queue: deque[FloatArray] = deque()

    def reset(self) -> None:
        """Call at the start of each demonstration: the stick starts at rest."""
        self._queue = deque(np.zeros(2) for _ in range(self.params.delay_steps))

    def act(self, intended: npt.ArrayLike) -> FloatArray:
        """The command given while the intent is `intended` (from the current state)."""
        self._queue.append(np.asarray(intended, dtype=np.float64).reshape(2))
        target = self._queue.popleft()
        return np.asarray(np.clip(target + self.rng.normal(0.0, 1.0, 2) * self.params.sd, -1, 1))


class RelabelModel:
    """A person labelling a replay: the intent a lag earlier, noisier near contact."""

    def __init__(
        self, params: RelabelParams, config: WorldConfig, rng: np.random.Generator
    ) -> None:
        self.params, self.config, self.rng = params, config, rng

    def label(
        self, states: Sequence[SceneState], intended: Sequence[npt.ArrayLike]
    ) -> list[FloatArray | None]:
        """Labels of the replayed `states`, whose intended controls are `intended`."""
        if len(states) != len(intended):
            raise ValueError("one intended control per replayed state")
        p = self.params
        wanted = [np.asarray(u, dtype=np.float64).reshape(2) for u in intended]
        out: list[FloatArray | None] = []
        for t, state in enumerate(states):
            if p.missing_p > 0 and self.rng.random() < p.missing_p:
                out.append(None)
                continue
            scale = 1.0 + p.contact_gain * near_contact(state, self.config)
            noise = self.rng.normal(0.0, 1.0, 2) * p.sd * scale
            out.append(np.asarray(np.clip(wanted[max(0, t - p.lag_steps)] + noise, -1.0, 1.0)))
        return out
