"""HG-DAgger (Kelly et al., ICRA 2019): the human-gated third way of collecting data.

The robot drives with θ_k; a person watching takes over when it goes wrong and hands back
once it has recovered. Only the frames the person drove are labelled (their commands);
θ_{k+1} is trained on the initial HC demonstrations plus the human-driven frames of every
iteration so far, from scratch or fine-tuned (`retrain`), as RC's DAgger is. Counting is
the paper's: a rollout is a demonstration whatever share of it the person drove, so HG
reports policies at the same m, m + n, …, m + K n as RC and can be paired with it.

The `Intervener` is the synthetic participant of `supervisors.intervention` in the
offline curves and a participant in the browser in the study; both give, per rollout, the
visited states, the human's command where they drove (`None` elsewhere) and who drove.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lfd_study.learning.loops import (
    Aggregate,
    Checkpoint,
    CheckpointCallback,
    Fitter,
    LabelledTrajectory,
    Policy,
    Retrain,
)
from lfd_study.learning.singulation import TrainingStateStream, lockstep
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.rollout import Control, rollout
from lfd_study.sim.rollout import Policy as SimPolicy
from lfd_study.sim.state import SceneState
from lfd_study.supervisors.intervention import (
    InterventionParams,
    InterventionPolicy,
    InterventionStats,
    intervention_stats,
)
from lfd_study.supervisors.noise import LabelNoise


@dataclass(frozen=True)
class InterventionRollout:
    """One gated rollout: labels only where the human drove, and who drove each step."""

    trajectory: LabelledTrajectory[SceneState, Control]
    drivers: tuple[str, ...]

    @property
    def stats(self) -> InterventionStats:
        return intervention_stats(list(self.drivers))


class SyntheticIntervener:
    """Rolls θ_k out from fresh training states with a synthetic person at the button."""

    def __init__(
        self,
        config: WorldConfig,
        states: TrainingStateStream,
        supervisor: SimPolicy,
        params: InterventionParams,
        hand: LabelNoise | None = None,
    ) -> None:
        self.config = config
        self.states = states
        self.supervisor = supervisor
        self.params = params
        self.hand = hand

    def intervene(
        self, policy: Policy[SceneState, Control], count: int
    ) -> list[InterventionRollout]:
        out = []
        for initial in self.states.take(count):
            gated = InterventionPolicy(lockstep(policy), self.supervisor, self.params, self.hand)
            episode = rollout(gated, self.config, initial)
            trajectory = LabelledTrajectory(episode.visited, tuple(gated.given), "intervention")
            out.append(InterventionRollout(trajectory, tuple(gated.drivers)))
        return out


@dataclass(frozen=True)
class IterationInterventions:
    """What the person did in iteration k (the rollouts of θ_k)."""

    iteration: int
    rollouts: tuple[InterventionStats, ...]

    @property
    def rate(self) -> float:
        """Share of all steps of the iteration that the person drove."""
        steps = sum(r.steps for r in self.rollouts)
        return sum(r.human_steps for r in self.rollouts) / steps if steps else 0.0

    @property
    def mean_length(self) -> float | None:
        """Mean take-over length in steps (None when nobody took over)."""
        runs = [n for r in self.rollouts for n in r.takeovers]
        return float(np.mean(runs)) if runs else None


def learn_hg_dagger(
    intervener: SyntheticIntervener,
    fitter: Fitter[SceneState, Control],
    initial: Aggregate[SceneState, Control],
    *,
    iterations: int,
    rollouts_per_iteration: int,
    retrain: Retrain = "scratch",
    on_checkpoint: CheckpointCallback[SceneState, Control] | None = None,
    interventions: list[IterationInterventions] | None = None,
) -> list[Checkpoint[SceneState, Control]]:
    """θ_0 on `initial`, then K rounds of gated rollouts; `interventions` collects, per
    iteration, the take-over statistics (the analysis's intervention rate and length)."""
    if iterations < 0 or rollouts_per_iteration < 1:
        raise ValueError("iterations must be ≥ 0 and rollouts_per_iteration ≥ 1")
    if initial.n_trajectories == 0:
        raise ValueError("HG-DAgger starts from the initial HC demonstrations; none given")
    data: Aggregate[SceneState, Control] = Aggregate(list(initial.trajectories))
    checkpoints: list[Checkpoint[SceneState, Control]] = []
    policy: Policy[SceneState, Control] | None = None
    for iteration in range(iterations + 1):
        policy = fitter.fit(data, policy if retrain == "finetune" else None)
        checkpoint = Checkpoint("hg", iteration, data.n_trajectories, data.n_pairs, policy)
        checkpoints.append(checkpoint)
        if on_checkpoint is not None:
            on_checkpoint(checkpoint)
        if iteration == iterations:
            break
        rollouts = intervener.intervene(policy, rollouts_per_iteration)
        for r in rollouts:
            data.add(r.trajectory)
        if interventions is not None:
            interventions.append(
                IterationInterventions(iteration, tuple(r.stats for r in rollouts))
            )
    return checkpoints


def human_frames(rollouts: Sequence[InterventionRollout]) -> int:
    """How many labelled (human-driven) frames the rollouts add."""
    return sum(len(r.trajectory.labelled_pairs()) for r in rollouts)
