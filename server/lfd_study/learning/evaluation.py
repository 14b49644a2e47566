"""Evaluation: roll a policy out on fixed initial states; surrogate loss in physical units.

Rollouts run all worlds in lockstep (`sim.rollout.rollout_batch`): each step renders every
unfinished world, runs *one* forward pass for the whole batch and steps each world with its
row of the result. A world is finished when the task is singulated (it counts as a success
after that many steps) or at the horizon. Policies are deterministic and
`CnnPolicy.predict` is batch-invariant, so the batched rollout equals rolling the states
out one by one (`batched=False`), which is kept as the reference the tests and the
benchmark compare against.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lfd_study.learning.dataset import Dataset
from lfd_study.learning.observations import StatePolicy
from lfd_study.learning.policies import ImagePolicy
from lfd_study.sim.config import ControlBounds, WorldConfig
from lfd_study.sim.initial_states import held_out_states
from lfd_study.sim.rollout import Policy, rollout, rollout_batch
from lfd_study.sim.state import SceneState


@dataclass(frozen=True)
class StateResult:
    """One held-out state's outcome."""

    index: int
    success: bool
    steps_to_success: int | None
    steps: int


@dataclass(frozen=True)
class EvaluationResult:
    """Success rate and steps to success over a fixed set of initial states."""

    results: tuple[StateResult, ...]

    @property
    def n_states(self) -> int:
        return len(self.results)

    @property
    def n_successes(self) -> int:
        return sum(r.success for r in self.results)

    @property
    def success_rate(self) -> float:
        return self.n_successes / self.n_states if self.results else math.nan

    @property
    def mean_steps_to_success(self) -> float | None:
        steps = [r.steps_to_success for r in self.results if r.steps_to_success is not None]
        return float(np.mean(steps)) if steps else None

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_states": self.n_states,
            "n_successes": self.n_successes,
            "success_rate": self.success_rate,
            "mean_steps_to_success": self.mean_steps_to_success,
            "per_state": [vars(r) for r in self.results],
        }


def evaluate(
    policy: Policy,
    config: WorldConfig,
    initial_states: Sequence[SceneState],
    *,
    batched: bool = True,
    horizon: int | None = None,
) -> EvaluationResult:
    """Success on each initial state; `batched=False` rolls the states out one at a time."""
    if batched:
        rollouts = rollout_batch(policy, config, initial_states, horizon=horizon)
    else:
        rollouts = [rollout(policy, config, state, horizon=horizon) for state in initial_states]
    return EvaluationResult(
        tuple(StateResult(i, r.success, r.success_step, r.steps) for i, r in enumerate(rollouts))
    )


def evaluate_policy(
    policy: ImagePolicy,
    config: WorldConfig,
    initial_states: Sequence[SceneState] | None = None,
    *,
    batched: bool = True,
) -> EvaluationResult:
    """Evaluate a trained policy, by default on the 30 held-out states."""
    states = held_out_states(config) if initial_states is None else initial_states
    return evaluate(StatePolicy(policy, config), config, states, batched=batched)


@dataclass(frozen=True)
class SurrogateLoss:
    """Mean absolute control error per step in the paper's Table 1 units."""

    translation_mm: float
    rotation_rad: float
    n_pairs: int

    @classmethod
    def of(
        cls, predicted: NDArray[np.floating], target: NDArray[np.floating], bounds: ControlBounds
    ) -> SurrogateLoss:
        """|predicted − target| of normalised (N, 2) controls, scaled to mm and rad."""
        if len(target) == 0:
            return cls(math.nan, math.nan, 0)
        error = np.abs(np.asarray(predicted, np.float64) - np.asarray(target, np.float64))
        rotation = float(error[:, 0].mean()) * math.radians(bounds.rotation_deg)
        translation = float(error[:, 1].mean()) * bounds.extension_cm * 10.0
        return cls(translation, rotation, len(target))

    def to_dict(self) -> dict[str, float | int]:
        return vars(self).copy()


def surrogate_loss_physical(
    policy: ImagePolicy, data: Dataset, bounds: ControlBounds
) -> SurrogateLoss:
    """|π(x) − u| on held-out labelled pairs, in mm of extension and rad of rotation.

    The original code (vision-amt `net6`) reports the mean absolute difference of each
    output scaled to physical units; so does this, through the world's control bounds.
    """
    if len(data) == 0:
        return SurrogateLoss(math.nan, math.nan, 0)
    chunks = [policy.predict(data.observations[i : i + 500]) for i in range(0, len(data), 500)]
    return SurrogateLoss.of(np.concatenate(chunks), data.controls, bounds)
