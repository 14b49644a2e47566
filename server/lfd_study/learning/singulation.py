"""The singulation task's answers to `loops.py`'s interfaces.

- `SupervisorDemonstrator`: HC teleoperation by the scripted supervisor; with a noise
  model the *noisy* control is both executed and recorded (a participant's hand is
  unsteady while driving, and the robot does what the hand did).
- `PolicyRoller`: RC rollouts of the current policy, all worlds in lockstep with one
  batched forward pass per step (`sim.rollout.rollout_batch`).
- `SupervisorLabeller`: retroactive labels of the robot's states by the scripted
  supervisor passed through a noise model (`None` = no label, dropped). The study engine
  answers the same `Labeller` interface with a human participant.
- `CnnFitter` / `LinearFitter`: render the aggregate once per trajectory (cached) and
  train a policy on it.

Episodes, demonstrations and rollouts alike, end when the task is singulated (or at the
horizon). Evaluation scores an episode a success the moment it singulates, so frames after
success never influence a score; recording them would only make the supervisor's idle
behaviour after success part of the data (a quarter of the training time at no benefit).

Initial states come from `TrainingStateStream`s of the simulator's versioned training set,
so that HC's demonstrations 21–60 and RC's rollouts 21–60 can start from the same states
(a paired comparison), and the same supervisor seed gives the same data on any machine.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from lfd_study.learning.dataset import Dataset
from lfd_study.learning.loops import Aggregate, LabelledTrajectory
from lfd_study.learning.loops import Policy as AnyPolicy
from lfd_study.learning.observations import StatePolicy, labelled_arrays
from lfd_study.learning.policies import CnnPolicy, LinearPolicy
from lfd_study.learning.presets import PolicyConfig, get_preset
from lfd_study.learning.training import ProgressCallback, train_policy
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import training_state
from lfd_study.sim.rollout import (
    Control,
    Policy,
    StatewisePolicy,
    label_episode,
    rollout,
    rollout_batch,
)
from lfd_study.sim.state import SceneState
from lfd_study.supervisors.noise import LabelNoise, NoNoise
from lfd_study.supervisors.noisy_policy import NoisyPolicy

Trajectory = LabelledTrajectory[SceneState, Control]


class TrainingStateStream:
    """Successive members of training stream `seed`, from index `start` on."""

    def __init__(self, config: WorldConfig, seed: int, start: int = 0) -> None:
        self.config = config
        self.seed = seed
        self.next_index = start

    def take(self, count: int) -> list[SceneState]:
        states = [training_state(self.config, self.seed, self.next_index + i) for i in range(count)]
        self.next_index += count
        return states


class SupervisorDemonstrator:
    """HC demonstrations: the supervisor (plus noise) drives the world from each state."""

    def __init__(
        self,
        config: WorldConfig,
        supervisor: Policy,
        states: TrainingStateStream,
        noise: LabelNoise | None = None,
    ) -> None:
        self.config = config
        self.hand = NoisyPolicy(supervisor, NoNoise() if noise is None else noise)
        self.states = states

    def demonstrate(self, count: int, rng: np.random.Generator) -> list[Trajectory]:
        """`rng` is unused: initial states come from the stream, noise has its own generator."""
        return [self._demonstrate(state) for state in self.states.take(count)]

    def _demonstrate(self, initial: SceneState) -> Trajectory:
        # The labels are what the hand gave (None: nothing, and the robot stood still).
        episode = rollout(self.hand, self.config, initial)
        return LabelledTrajectory(episode.visited, tuple(self.hand.given), "supervisor")


def lockstep(policy: AnyPolicy[SceneState, Control]) -> Policy:
    """`policy` as the batched loop takes it: itself when it answers `select_actions` (one
    forward pass for many worlds), else one state at a time (a β-mixture, say)."""
    return policy if isinstance(policy, Policy) else _OneStateAtATime(policy)


class _OneStateAtATime(StatewisePolicy):
    """A task-independent policy (one state per call) seen by the batched rollout loop."""

    def __init__(self, policy: AnyPolicy[SceneState, Control]) -> None:
        self.policy = policy

    def reset(self) -> None:
        self.policy.reset()

    def select_action(self, state: SceneState) -> Control:
        return np.asarray(self.policy.select_action(state), dtype=np.float64)


class PolicyRoller:
    """RC rollouts from fresh training states, stepped in lockstep."""

    def __init__(self, config: WorldConfig, states: TrainingStateStream) -> None:
        self.config = config
        self.states = states

    def rollout(
        self, policy: AnyPolicy[SceneState, Control], count: int, rng: np.random.Generator
    ) -> list[list[SceneState]]:
        """The states in which the robot chose a control (β-mixing lives in the policy)."""
        initial = self.states.take(count)
        return [list(r.visited) for r in rollout_batch(lockstep(policy), self.config, initial)]


class SupervisorLabeller:
    """Retroactive labels: the supervisor's control in each visited state, through noise."""

    def __init__(self, supervisor: Policy, noise: LabelNoise | None = None) -> None:
        self.supervisor = supervisor
        self.noise = noise

    def label(self, rollouts: Sequence[Sequence[SceneState]]) -> list[list[Control | None]]:
        out: list[list[Control | None]] = []
        for states in rollouts:
            clean = label_episode(self.supervisor, states)
            if self.noise is None:
                out.append(list(clean))
            else:
                out.append([self.noise.apply(u) for u in clean])
        return out


class PolicyFitter:
    """Trains an image policy on the aggregate; renders each trajectory only once.

    Every fit uses the same `seed`, so a policy is a function of its data alone (the
    paper retrains from scratch per policy). `threads` bounds torch's threads.
    """

    default_preset: ClassVar[str] = "fast"

    def __init__(
        self,
        config: WorldConfig,
        preset: PolicyConfig | str | None = None,
        *,
        seed: int = 0,
        threads: int | None = None,
        device: str | torch.device | None = None,
        progress: ProgressCallback | None = None,
        selection: Aggregate[SceneState, Control] | None = None,
    ) -> None:
        chosen = self.default_preset if preset is None else preset
        self.config = config
        self.preset = get_preset(chosen) if isinstance(chosen, str) else chosen
        self.seed = seed
        self.threads = threads
        self.device = device
        self.progress = progress
        self._cache: dict[int, tuple[Trajectory, NDArray[np.uint8], NDArray[np.float32]]] = {}
        self.last_dataset: Dataset | None = None
        self.last_trajectories: list[Trajectory] = []
        # Rendered once: the selection set of presets that select their epoch on one.
        self.selection = self.dataset(selection) if selection is not None else None

    def signature(self) -> str:
        """What decides a fit besides its data: equal signatures give equal policies."""
        return f"{type(self).__name__}/{self.preset!r}/{self.seed}/{self.device}"

    def dataset(self, data: Aggregate[SceneState, Control]) -> Dataset:
        """The aggregate as arrays (what the study engine trains on, too)."""
        arrays = [self._arrays(t) for t in data.trajectories]
        return Dataset.from_trajectories(
            arrays, world=self.config.to_dict(), resolution=self.preset.resolution
        )

    def _arrays(self, trajectory: Trajectory) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        cached = self._cache.get(id(trajectory))
        if cached is None or cached[0] is not trajectory:
            obs, ctl = labelled_arrays(
                trajectory.states, trajectory.controls, self.config, self.preset.resolution
            )
            cached = (trajectory, obs, ctl)
            self._cache[id(trajectory)] = cached
        return cached[1], cached[2]

    def fit(
        self,
        data: Aggregate[SceneState, Control],
        warm_start: AnyPolicy[SceneState, Control] | None,
    ) -> StatePolicy:
        previous = warm_start.policy if isinstance(warm_start, StatePolicy) else None
        self.last_dataset = self.dataset(data)
        self.last_trajectories = list(data.trajectories)
        policy = train_policy(
            self.last_dataset,
            self.preset,
            seed=self.seed,
            progress=self.progress,
            threads=self.threads,
            device=self.device,
            warm_start=previous if isinstance(previous, CnnPolicy | LinearPolicy) else None,
            selection=self.selection,
        )
        return StatePolicy(policy, self.config)


class CnnFitter(PolicyFitter):
    """The paper's CNN (the `fast` preset unless told otherwise)."""

    default_preset = "fast"


class LinearFitter(PolicyFitter):
    """The low-expressiveness ablation: ridge regression on pooled pixels."""

    default_preset = "linear"
