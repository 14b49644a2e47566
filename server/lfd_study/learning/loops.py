"""HC (supervised) and RC (DAgger) learning loops, written once for every task.

The same two loops drive the singulation study, the grid world, the point mass and the
DAG counter-example. Everything task-specific sits behind four small interfaces:

- a `Demonstrator` produces supervisor-driven trajectories (teleoperation in HC);
- a `Roller` rolls a policy out and returns the states the *robot* visited;
- a `Labeller` says, for each visited state, what the supervisor would have done
  (`None` when it gives no label: such states are dropped, never zero-labelled);
- a `Fitter` turns aggregated (state, control) pairs into a policy, from scratch (the
  paper) or warm-started from the previous policy (fine-tuning).

A synthetic supervisor answers these interfaces in simulation; the study engine answers
them with a human participant through the web app. Counting follows the paper: the unit of
data is a trajectory ("demonstration"), so RC with m initial demos, K iterations and n
rollouts per iteration reports policies at m, m + n, …, m + K n demonstrations.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Generic, Literal, Protocol, TypeVar

import numpy as np

S = TypeVar("S")
U = TypeVar("U")
S_contra = TypeVar("S_contra", contravariant=True)
S_co = TypeVar("S_co", covariant=True)
U_co = TypeVar("U_co", covariant=True)
U_contra = TypeVar("U_contra", contravariant=True)

Retrain = Literal["scratch", "finetune"]


class Policy(Protocol[S_contra, U_co]):
    """The policy face for any task: `reset` before an episode, `select_action` per step.

    The singulation task's `sim.rollout.Policy` is this face over `SceneState`s plus
    `select_actions`, one step of many episodes at once (the batched rollout loop).
    """

    def reset(self) -> None: ...

    def select_action(self, state: S_contra) -> U_co: ...


@dataclass(frozen=True)
class LabelledTrajectory(Generic[S, U]):
    """States in visiting order with one control per state (`None` = no label).

    `driver` records who chose the executed controls: the supervisor ("supervisor", an HC
    demonstration), the robot's policy ("robot", an RC rollout labelled afterwards) or
    both ("intervention", an HG-DAgger rollout: the human's take-overs carry the labels,
    the robot's steps none; `learning.hg_dagger`).
    """

    states: tuple[S, ...]
    controls: tuple[U | None, ...]
    driver: Literal["supervisor", "robot", "intervention"]

    def __post_init__(self) -> None:
        if len(self.states) != len(self.controls):
            raise ValueError(
                f"{len(self.states)} states but {len(self.controls)} controls in a trajectory"
            )

    def labelled_pairs(self) -> list[tuple[S, U]]:
        """(state, control) pairs that carry a label, in order."""
        return [(s, u) for s, u in zip(self.states, self.controls, strict=True) if u is not None]


@dataclass
class Aggregate(Generic[S, U]):
    """DAgger's data set D_k: every labelled trajectory so far, in arrival order."""

    trajectories: list[LabelledTrajectory[S, U]] = field(default_factory=list)

    def add(self, trajectory: LabelledTrajectory[S, U]) -> None:
        self.trajectories.append(trajectory)

    @property
    def n_trajectories(self) -> int:
        return len(self.trajectories)

    @property
    def n_pairs(self) -> int:
        return sum(len(t.labelled_pairs()) for t in self.trajectories)

    def pairs(self) -> list[tuple[S, U]]:
        return [p for t in self.trajectories for p in t.labelled_pairs()]


class Demonstrator(Protocol[S, U]):
    """Supervisor-driven trajectories: the controls executed are the labels."""

    def demonstrate(
        self, count: int, rng: np.random.Generator
    ) -> list[LabelledTrajectory[S, U]]: ...


class Roller(Protocol[S_co, U_contra]):
    """Rolls `policy` out from `count` fresh initial states; returns the visited states.

    Implementations are free to step all rollouts in lockstep (one batched forward pass).
    """

    def rollout(
        self, policy: Policy[S_co, U_contra], count: int, rng: np.random.Generator
    ) -> Sequence[Sequence[S_co]]: ...


class Labeller(Protocol[S_contra, U_co]):
    """Retroactive labels for robot-visited states (`None` where no label was given)."""

    def label(self, rollouts: Sequence[Sequence[S_contra]]) -> Sequence[Sequence[U_co | None]]: ...


class Fitter(Protocol[S, U]):
    """Trains a policy on the aggregate; `warm_start` is the previous policy or `None`."""

    def fit(self, data: Aggregate[S, U], warm_start: Policy[S, U] | None) -> Policy[S, U]: ...


@dataclass(frozen=True)
class Checkpoint(Generic[S, U]):
    """A policy trained on `n_demos` trajectories (`n_pairs` labelled pairs)."""

    algorithm: Literal["hc", "rc", "hg"]
    iteration: int
    n_demos: int
    n_pairs: int
    policy: Policy[S, U]


CheckpointCallback = Callable[[Checkpoint[S, U]], None]


def learn_hc(
    demonstrator: Demonstrator[S, U],
    fitter: Fitter[S, U],
    demo_counts: Sequence[int],
    rng: np.random.Generator,
    on_checkpoint: CheckpointCallback[S, U] | None = None,
) -> list[Checkpoint[S, U]]:
    """Supervised learning on all demonstrations so far, retrained at each count.

    Demonstrations are collected incrementally, so the policy at 40 demos sees the same
    first 20 as the policy at 20 — as a participant's growing data set does.
    """
    counts = _check_counts(demo_counts)
    data: Aggregate[S, U] = Aggregate()
    checkpoints: list[Checkpoint[S, U]] = []
    for iteration, count in enumerate(counts):
        for trajectory in demonstrator.demonstrate(count - data.n_trajectories, rng):
            data.add(trajectory)
        policy = fitter.fit(data, None)
        checkpoint = Checkpoint("hc", iteration, data.n_trajectories, data.n_pairs, policy)
        checkpoints.append(checkpoint)
        if on_checkpoint is not None:
            on_checkpoint(checkpoint)
    return checkpoints


def learn_dagger(
    demonstrator: Demonstrator[S, U],
    roller: Roller[S, U],
    labeller: Labeller[S, U],
    fitter: Fitter[S, U],
    *,
    initial_demos: int,
    iterations: int,
    rollouts_per_iteration: int,
    rng: np.random.Generator,
    beta: float = 0.0,
    expert: Policy[S, U] | None = None,
    retrain: Retrain = "scratch",
    initial: Aggregate[S, U] | None = None,
    on_checkpoint: CheckpointCallback[S, U] | None = None,
) -> list[Checkpoint[S, U]]:
    """DAgger: train θ_k on D_k, roll θ_k out, label every visited state, aggregate.

    With `beta` > 0 each rollout step executes `expert`'s control with probability β (the
    original DAgger); the paper uses β = 0 because a human labels a slowed-down video
    afterwards. `initial` lets HC and RC share the same first m demonstrations, as the
    study's participants do.
    """
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"beta must be in [0, 1], got {beta}")
    if beta > 0.0 and expert is None:
        raise ValueError("beta > 0 needs an expert policy to mix in")
    if iterations < 0 or rollouts_per_iteration < 1:
        raise ValueError("iterations must be ≥ 0 and rollouts_per_iteration ≥ 1")
    data: Aggregate[S, U] = Aggregate(list(initial.trajectories)) if initial else Aggregate()
    missing = initial_demos - data.n_trajectories
    if missing < 0:
        raise ValueError(f"initial data has {data.n_trajectories} > {initial_demos} demos")
    for trajectory in demonstrator.demonstrate(missing, rng):
        data.add(trajectory)

    checkpoints: list[Checkpoint[S, U]] = []
    policy: Policy[S, U] | None = None
    for iteration in range(iterations + 1):
        policy = fitter.fit(data, policy if retrain == "finetune" else None)
        checkpoint = Checkpoint("rc", iteration, data.n_trajectories, data.n_pairs, policy)
        checkpoints.append(checkpoint)
        if on_checkpoint is not None:
            on_checkpoint(checkpoint)
        if iteration == iterations:
            break
        acting = policy if beta == 0.0 or expert is None else MixedPolicy(policy, expert, beta, rng)
        rollouts = roller.rollout(acting, rollouts_per_iteration, rng)
        labels = labeller.label(rollouts)
        for states, controls in zip(rollouts, labels, strict=True):
            data.add(LabelledTrajectory(tuple(states), tuple(controls), "robot"))
    return checkpoints


class MixedPolicy(Generic[S, U]):
    """DAgger's β-mixture: the expert's control with probability β, else the learner's."""

    def __init__(
        self, learner: Policy[S, U], expert: Policy[S, U], beta: float, rng: np.random.Generator
    ) -> None:
        self.learner = learner
        self.expert = expert
        self.beta = beta
        self.rng = rng

    def reset(self) -> None:
        self.learner.reset()
        self.expert.reset()

    def select_action(self, state: S) -> U:
        if self.rng.random() < self.beta:
            return self.expert.select_action(state)
        return self.learner.select_action(state)


def _check_counts(demo_counts: Sequence[int]) -> list[int]:
    counts = list(demo_counts)
    if not counts or any(c < 1 for c in counts) or counts != sorted(set(counts)):
        raise ValueError(f"demo counts must be positive and strictly increasing: {counts}")
    return counts
