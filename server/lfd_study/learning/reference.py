"""Common test sets for the surrogate loss, so that HC and RC policies meet the same states.

Table I scores each policy on a held-out split of its *own* data (`training.splits`). An
RC policy's split is mostly robot rollouts, an HC policy's is supervisor demonstrations,
so the two figures measure different things: on the first state set RC's was 3.5–5× HC's,
while on common sets the two were close on the states each visits and RC was ~3× worse on
supervisor demonstrations. Two common sets stand beside Table I's figure:

- `ReferenceDemos`: supervisor demonstrations from a reserved training stream whose
  states no learner trains on (the same pairs for every policy of a world config);
- `visited_loss`: the supervisor's labels on the states the policy itself visits when
  rolled out on the held-out evaluation states.

The reserved streams also supply `selection` sets for presets that select their epoch
(`CnnConfig.selection = "best"`): supervisor demonstrations apart from every aggregate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from lfd_study.learning.evaluation import SurrogateLoss
from lfd_study.learning.singulation import (
    SupervisorDemonstrator,
    TrainingStateStream,
    Trajectory,
)
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.rollout import Policy, Rollout
from lfd_study.sim.state import SceneState

#: Training-stream seeds reserved for the common test set and for selection sets.
#: `learn-curve` draws supervisor `s` of seed `k` from stream `1000 k + s`, far below.
REFERENCE_STREAM = 10**9
SELECTION_STREAM = 10**9 + 1
REFERENCE_DEMOS = 10


@dataclass(frozen=True)
class ReferenceDemos:
    """Noiseless supervisor demonstrations from one reserved stream, as state/label pairs."""

    trajectories: tuple[Trajectory, ...]

    @classmethod
    def make(
        cls,
        config: WorldConfig,
        supervisor: Policy,
        stream: int = REFERENCE_STREAM,
        count: int = REFERENCE_DEMOS,
    ) -> ReferenceDemos:
        demonstrator = SupervisorDemonstrator(
            config, supervisor, TrainingStateStream(config, stream)
        )
        return cls(tuple(demonstrator.demonstrate(count, np.random.default_rng(0))))

    def pairs(self) -> tuple[list[SceneState], NDArray[np.float64]]:
        states = [s for t in self.trajectories for s, _ in t.labelled_pairs()]
        labels = [u for t in self.trajectories for _, u in t.labelled_pairs()]
        return states, np.asarray(labels, np.float64).reshape(-1, 2)

    def loss(self, policy: Policy, config: WorldConfig) -> SurrogateLoss:
        states, labels = self.pairs()
        return state_loss(policy, states, labels, config)


def state_loss(
    policy: Policy,
    states: Sequence[SceneState],
    labels: NDArray[np.float64],
    config: WorldConfig,
) -> SurrogateLoss:
    """Table I's units for any state-level policy (image, rich view or state vector)."""
    if not states:
        return SurrogateLoss.of(np.zeros((0, 2)), np.zeros((0, 2)), config.bounds)
    chunks = [policy.select_actions(states[i : i + 500]) for i in range(0, len(states), 500)]
    predicted = np.concatenate(chunks)
    return SurrogateLoss.of(predicted, labels, config.bounds)


def visited_loss(
    policy: Policy,
    rollouts: Sequence[Rollout],
    supervisor: Policy,
    config: WorldConfig,
    stride: int = 5,
) -> SurrogateLoss:
    """The loss on every `stride`-th state the policy visited, against the supervisor.

    Subsampling keeps the supervisor's planning (~10 ms a state) affordable; the mean over
    every fifth state is an unbiased estimate of the mean over all of them.
    """
    states = [s for r in rollouts for s in r.visited[::stride]]
    labels = np.asarray(supervisor.select_actions(states), np.float64).reshape(-1, 2)
    return state_loss(policy, states, labels, config)
