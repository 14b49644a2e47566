"""The singulation task's answers to `loops.py`'s interfaces.

- `SupervisorDemonstrator`: HC teleoperation by the scripted supervisor; with a noise
  model the *noisy* control is both executed and recorded (a participant's hand is
  unsteady while driving, and the robot does what the hand did).
- `PolicyRoller`: RC rollouts of the current policy, all worlds in lockstep with one
  batched forward pass per step.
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

from collections.abc import Callable, Sequence
from typing import ClassVar, Protocol

import numpy as np
import torch
from numpy.typing import NDArray

from lfd_study.learning.dataset import Dataset
from lfd_study.learning.evaluation import rollout_batch
from lfd_study.learning.loops import Aggregate, LabelledTrajectory, Policy
from lfd_study.learning.observations import StatePolicy, labelled_arrays
from lfd_study.learning.policies import CnnPolicy, LinearPolicy
from lfd_study.learning.presets import PolicyConfig, get_preset
from lfd_study.learning.training import ProgressCallback, train_policy
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import training_state
from lfd_study.sim.state import SceneState
from lfd_study.sim.success import is_singulated
from lfd_study.sim.world import SingulationWorld
from lfd_study.supervisors.noise import LabelNoise

Control = NDArray[np.float64]
Trajectory = LabelledTrajectory[SceneState, Control]


class Supervisor(Protocol):
    """The scripted supervisor's interface (a human answers it through the study engine)."""

    def act(self, state: SceneState) -> Control: ...

    def label_states(self, states: Sequence[SceneState]) -> list[Control]: ...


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
        supervisor: Supervisor,
        states: TrainingStateStream,
        noise: LabelNoise | None = None,
    ) -> None:
        self.config = config
        self.supervisor = supervisor
        self.states = states
        self.noise = noise

    def demonstrate(self, count: int, rng: np.random.Generator) -> list[Trajectory]:
        """`rng` is unused: initial states come from the stream, noise has its own generator."""
        return [self._demonstrate(state) for state in self.states.take(count)]

    def _demonstrate(self, initial: SceneState) -> Trajectory:
        world = SingulationWorld(self.config)
        world.reset_to(initial)
        state = initial
        states: list[SceneState] = []
        labels: list[Control | None] = []
        done = is_singulated(initial, self.config)
        for _ in range(self.config.horizon):
            if done:
                break
            control = np.asarray(self.supervisor.act(state), dtype=np.float64)
            label = control if self.noise is None else self.noise.apply(control)
            states.append(state)
            labels.append(label)
            # A participant who gives no input leaves the robot still.
            world.step(np.zeros(2) if label is None else label)
            state = world.state()
            done = world.is_success()
        return LabelledTrajectory(tuple(states), tuple(labels), "supervisor")


def act_batch_of(policy: Policy[SceneState, Control]) -> Callable[[Sequence[SceneState]], Control]:
    """One forward pass for many states when the policy allows it, else one call each."""
    if isinstance(policy, StatePolicy):
        return policy.act_batch

    def each(states: Sequence[SceneState]) -> Control:
        return np.array([np.asarray(policy(s), dtype=np.float64) for s in states]).reshape(-1, 2)

    return each


class PolicyRoller:
    """RC rollouts from fresh training states, stepped in lockstep."""

    def __init__(self, config: WorldConfig, states: TrainingStateStream) -> None:
        self.config = config
        self.states = states

    def rollout(
        self, policy: Policy[SceneState, Control], count: int, rng: np.random.Generator
    ) -> list[list[SceneState]]:
        """The states in which the robot chose a control (β-mixing lives in the policy)."""
        initial = self.states.take(count)
        rollouts = rollout_batch(act_batch_of(policy), self.config, initial)
        return [list(r.states) for r in rollouts]


class SupervisorLabeller:
    """Retroactive labels: the supervisor's control in each visited state, through noise."""

    def __init__(self, supervisor: Supervisor, noise: LabelNoise | None = None) -> None:
        self.supervisor = supervisor
        self.noise = noise

    def label(self, rollouts: Sequence[Sequence[SceneState]]) -> list[list[Control | None]]:
        out: list[list[Control | None]] = []
        for states in rollouts:
            clean = self.supervisor.label_states(list(states)) if states else []
            if self.noise is None:
                out.append([np.asarray(u, dtype=np.float64) for u in clean])
            else:
                out.append([self.noise.apply(np.asarray(u, dtype=np.float64)) for u in clean])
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
        warm_start: Policy[SceneState, Control] | None,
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
