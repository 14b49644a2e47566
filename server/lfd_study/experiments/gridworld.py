"""Section IV-A: does RC's advantage vanish as the policy class grows more expressive?

A 15×15 grid with 8 % penalty cells (−10), one goal (+10) to reach and stay at, five
actions and slippery dynamics; value iteration gives the supervisor. HC and RC learn the
supervisor with a linear SVM on (x, y) (low expressiveness: each action's region is an
intersection of half-planes, so the supervisor's detours round penalties are out of
reach), a depth-100 decision tree (high: it can represent any table on the grid) and the
same tree with 30 % of labels replaced by a random action.

Definitions (the paper leaves them open):
- Reward is collected on arrival: a trajectory's return is Σ_{t=1..T} r(x_t).
- A slip (probability 0.16) sends the robot where one of the *other four* actions would
  have taken it, uniformly; moving into a wall leaves it in place.
- The supervisor is the greedy policy of discounted value iteration (γ = 0.95): a
  stationary map of (x, y), as the robot's policy must be. Ties go to the lower action
  index (Left, Right, Forward, Backward, Stay).
- Each environment has a fixed start cell. Environments whose supervisor earns less than
  `min_supervisor_return` in expectation (e.g. the goal walled off by penalties or out of
  reach within T) are redrawn, so that the normalised score is a ratio of a well-defined
  positive quantity.
- Performance = E[return of the robot] / E[return of the supervisor], both computed
  *exactly* by propagating the state distribution through the T steps (no Monte Carlo).
- Label noise corrupts only the recorded label: the supervisor still executes its own
  action while demonstrating, as the paper applies the noise "to the observed label".
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.svm import LinearSVC
from sklearn.tree import DecisionTreeClassifier

from lfd_study.experiments.common import (
    Advance,
    columns_mean_se,
    no_progress,
    spawn,
    write_csv,
)
from lfd_study.experiments.plotting import COLOURS, Curve, Panel, save_panels
from lfd_study.learning.loops import (
    Aggregate,
    Checkpoint,
    LabelledTrajectory,
    Policy,
    learn_dagger,
    learn_hc,
)

ACTIONS = ("left", "right", "forward", "backward", "stay")
MOVES = np.array([(-1, 0), (1, 0), (0, 1), (0, -1), (0, 0)])
N_ACTIONS = len(ACTIONS)

Cell = int
Action = int


@dataclass(frozen=True)
class GridConfig:
    """The environment family of section IV-A."""

    size: int = 15
    penalty_fraction: float = 0.08
    penalty_reward: float = -10.0
    goal_reward: float = 10.0
    slip: float = 0.16
    horizon: int = 30
    discount: float = 0.95
    min_supervisor_return: float = 100.0
    """10 · T / 3: the supervisor spends on average ≥ a third of the horizon at the goal."""


@dataclass(frozen=True)
class GridWorld:
    """A rectangular grid; cell index = y · width + x."""

    width: int
    height: int
    rewards: np.ndarray
    start: Cell
    slip: float
    next_cell: np.ndarray = field(repr=False)
    """(cells, actions): where each action leads without a slip."""
    transitions: np.ndarray = field(repr=False)
    """(actions, cells, cells): P(x' | x, u)."""

    @classmethod
    def build(
        cls, width: int, height: int, rewards: np.ndarray, start: Cell, slip: float
    ) -> GridWorld:
        n = width * height
        if rewards.shape != (n,):
            raise ValueError(f"rewards must have shape ({n},), got {rewards.shape}")
        xs, ys = np.arange(n) % width, np.arange(n) // width
        nx = np.clip(xs[:, None] + MOVES[None, :, 0], 0, width - 1)
        ny = np.clip(ys[:, None] + MOVES[None, :, 1], 0, height - 1)
        next_cell = ny * width + nx
        transitions = np.zeros((N_ACTIONS, n, n))
        cells = np.arange(n)
        for a in range(N_ACTIONS):
            np.add.at(transitions[a], (cells, next_cell[:, a]), 1.0 - slip)
            for other in range(N_ACTIONS):
                if other != a:
                    np.add.at(transitions[a], (cells, next_cell[:, other]), slip / (N_ACTIONS - 1))
        return cls(width, height, rewards.astype(float), start, slip, next_cell, transitions)

    @property
    def n_cells(self) -> int:
        return self.width * self.height

    def step(self, cell: Cell, action: Action, rng: np.random.Generator) -> Cell:
        if rng.random() < self.slip:
            action = (action + 1 + int(rng.integers(N_ACTIONS - 1))) % N_ACTIONS
        return int(self.next_cell[cell, action])

    def features(self, cells: np.ndarray) -> np.ndarray:
        """(x, y) scaled to [-1, 1]: the paper's state, in a range the SVM likes."""
        x = cells % self.width / max(self.width - 1, 1)
        y = cells // self.width / max(self.height - 1, 1)
        return np.stack([2.0 * x - 1.0, 2.0 * y - 1.0], axis=1)


def value_iteration(
    world: GridWorld, discount: float, tol: float = 1e-10, max_sweeps: int = 100_000
) -> tuple[np.ndarray, np.ndarray]:
    """Discounted optimal values V(x) and the greedy policy (ties → lower action index)."""
    values = np.zeros(world.n_cells)
    for _ in range(max_sweeps):
        q = world.transitions @ (world.rewards + discount * values)
        updated = q.max(axis=0)
        if np.max(np.abs(updated - values)) < tol:
            values = updated
            break
        values = updated
    q = world.transitions @ (world.rewards + discount * values)
    return values, np.argmax(q, axis=0)


def expected_return(world: GridWorld, table: np.ndarray, horizon: int) -> float:
    """E[Σ_{t=1..T} r(x_t)] under a deterministic policy table, exactly."""
    step = world.transitions[table, np.arange(world.n_cells)]
    occupancy = np.zeros(world.n_cells)
    occupancy[world.start] = 1.0
    total = 0.0
    for _ in range(horizon):
        occupancy = occupancy @ step
        total += float(occupancy @ world.rewards)
    return total


def random_world(config: GridConfig, rng: np.random.Generator) -> tuple[GridWorld, np.ndarray]:
    """Draw an environment (redrawn until the supervisor does well) and its supervisor."""
    n = config.size * config.size
    n_penalties = round(config.penalty_fraction * n)
    for _ in range(1000):
        cells = rng.permutation(n)
        goal, penalties, start = cells[0], cells[1 : 1 + n_penalties], int(cells[1 + n_penalties])
        rewards = np.zeros(n)
        rewards[penalties] = config.penalty_reward
        rewards[goal] = config.goal_reward
        world = GridWorld.build(config.size, config.size, rewards, start, config.slip)
        _, supervisor = value_iteration(world, config.discount)
        if expected_return(world, supervisor, config.horizon) >= config.min_supervisor_return:
            return world, supervisor
    raise RuntimeError("could not draw an environment the supervisor solves; check GridConfig")


class TablePolicy:
    """A policy stored as one action per cell (classifiers are evaluated once, not per step)."""

    def __init__(self, table: np.ndarray) -> None:
        self.table = table

    def reset(self) -> None:
        """A fixed table: nothing to forget."""

    def select_action(self, state: Cell) -> Action:
        return int(self.table[state])


class GridSupervisor:
    """The value-iteration supervisor as HC demonstrator and RC labeller.

    `label_noise` is the probability that a recorded label is replaced by an action drawn
    uniformly from all five; the draws come from `label_rng` because the labeller
    interface takes no generator.
    """

    def __init__(
        self,
        world: GridWorld,
        table: np.ndarray,
        horizon: int,
        label_noise: float,
        label_rng: np.random.Generator,
    ) -> None:
        self.world = world
        self.table = table
        self.horizon = horizon
        self.label_noise = label_noise
        self.label_rng = label_rng

    def _labels(self, states: Sequence[Cell]) -> tuple[Action, ...]:
        labels = self.table[np.asarray(states, dtype=int)]
        if self.label_noise > 0.0:
            flip = self.label_rng.random(labels.size) < self.label_noise
            labels = np.where(flip, self.label_rng.integers(N_ACTIONS, size=labels.size), labels)
        return tuple(int(a) for a in labels)

    def demonstrate(
        self, count: int, rng: np.random.Generator
    ) -> list[LabelledTrajectory[Cell, Action]]:
        demos = []
        for _ in range(count):
            states = _roll(self.world, lambda c: int(self.table[c]), self.horizon, rng)
            demos.append(LabelledTrajectory(tuple(states), self._labels(states), "supervisor"))
        return demos

    def label(self, rollouts: Sequence[Sequence[Cell]]) -> list[tuple[Action, ...]]:
        return [self._labels(states) for states in rollouts]


class GridRoller:
    """Rolls the robot's policy out from the environment's start cell."""

    def __init__(self, world: GridWorld, horizon: int) -> None:
        self.world = world
        self.horizon = horizon

    def rollout(
        self, policy: Policy[Cell, Action], count: int, rng: np.random.Generator
    ) -> list[list[Cell]]:
        rollouts = []
        for _ in range(count):
            policy.reset()
            rollouts.append(_roll(self.world, policy.select_action, self.horizon, rng))
        return rollouts


def _roll(
    world: GridWorld, policy: Callable[[Cell], Action], horizon: int, rng: np.random.Generator
) -> list[Cell]:
    """States x_0 … x_{T-1}: the T states at which a control is chosen."""
    cell = world.start
    states = []
    for _ in range(horizon):
        states.append(cell)
        cell = world.step(cell, policy(cell), rng)
    return states


ClassifierName = Literal["linear_svm", "tree"]


def make_classifier(name: ClassifierName, seed: int) -> LinearSVC | DecisionTreeClassifier:
    if name == "linear_svm":
        return LinearSVC(C=1.0, max_iter=5000)
    return DecisionTreeClassifier(max_depth=100, random_state=seed)


class ClassifierFitter:
    """Fits a classifier on (x, y) → action from scratch and tabulates it over the grid."""

    def __init__(self, world: GridWorld, classifier: ClassifierName, seed: int = 0) -> None:
        self.world = world
        self.classifier = classifier
        self.seed = seed

    def fit(
        self, data: Aggregate[Cell, Action], warm_start: Policy[Cell, Action] | None
    ) -> TablePolicy:
        pairs = data.pairs()
        cells = np.array([s for s, _ in pairs], dtype=int)
        labels = np.array([u for _, u in pairs], dtype=int)
        classes = np.unique(labels)
        if classes.size == 1:  # one action seen: every classifier would predict it
            return TablePolicy(np.full(self.world.n_cells, classes[0]))
        model = make_classifier(self.classifier, self.seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            model.fit(self.world.features(cells), labels)
        grid = self.world.features(np.arange(self.world.n_cells))
        return TablePolicy(np.asarray(model.predict(grid), dtype=int))


@dataclass(frozen=True)
class GridSetting:
    """One panel of Fig. 2."""

    name: str
    title: str
    classifier: ClassifierName
    label_noise: float


SETTINGS = (
    GridSetting("linear_svm", "Low expressiveness (linear SVM)", "linear_svm", 0.0),
    GridSetting("tree", "High expressiveness (tree, depth 100)", "tree", 0.0),
    GridSetting("noisy_tree", "Noisy labels (tree, 30 % random)", "tree", 0.3),
)


@dataclass(frozen=True)
class GridExperimentConfig:
    world: GridConfig = GridConfig()
    environments: int = 100
    demo_counts: tuple[int, ...] = (1, 2, 3, 4, 6, 8, 10, 12, 15, 20, 25, 30)
    settings: tuple[GridSetting, ...] = SETTINGS

    @classmethod
    def quick(cls) -> GridExperimentConfig:
        return cls(environments=6, demo_counts=(1, 3, 6, 10))


@dataclass(frozen=True)
class GridResult:
    """Normalised performance, (environments × demo counts), per setting and algorithm."""

    config: GridExperimentConfig
    performance: dict[tuple[str, str], np.ndarray]
    supervisor_returns: np.ndarray

    def rows(self) -> list[dict[str, object]]:
        rows: list[dict[str, object]] = []
        for (setting, algorithm), values in self.performance.items():
            mean, se = columns_mean_se(values)
            for i, count in enumerate(self.config.demo_counts):
                rows.append(
                    {
                        "setting": setting,
                        "algorithm": algorithm,
                        "n_demos": count,
                        "mean": float(mean[i]),
                        "se": float(se[i]),
                        "n_environments": values.shape[0],
                    }
                )
        return rows

    def summary(self) -> dict[str, object]:
        out: dict[str, object] = {
            "environments": int(self.supervisor_returns.size),
            "supervisor_return_mean": float(self.supervisor_returns.mean()),
            "max_demos": self.config.demo_counts[-1],
        }
        for setting in self.config.settings:
            finals = {}
            for algorithm in ("hc", "rc"):
                mean, se = columns_mean_se(self.performance[setting.name, algorithm])
                finals[algorithm] = {
                    "mean": round(float(mean[-1]), 4),
                    "se": round(float(se[-1]), 4),
                }
            gap = (
                self.performance[setting.name, "rc"][:, -1]
                - self.performance[setting.name, "hc"][:, -1]
            )
            diff_mean, diff_se = columns_mean_se(gap[:, None])
            finals["rc_minus_hc"] = {
                "mean": round(float(diff_mean[0]), 4),
                "se": round(float(diff_se[0]), 4),
            }
            out[setting.name] = finals
        return out


def run_gridworld(
    config: GridExperimentConfig, rng: np.random.Generator, advance: Advance = no_progress
) -> GridResult:
    """All settings on the same environments; HC and RC share their first demonstration."""
    counts = config.demo_counts
    performance = {
        (s.name, a): np.zeros((config.environments, len(counts)))
        for s in config.settings
        for a in ("hc", "rc")
    }
    supervisor_returns = np.zeros(config.environments)
    for env_index, env_rng in enumerate(spawn(rng, config.environments)):
        world, table = random_world(config.world, env_rng)
        horizon = config.world.horizon
        supervisor_return = expected_return(world, table, horizon)
        supervisor_returns[env_index] = supervisor_return
        for setting in config.settings:
            seed = int(env_rng.integers(2**63))
            for algorithm, scores in _learn_both(world, table, setting, counts, horizon, seed):
                performance[setting.name, algorithm][env_index] = scores / supervisor_return
        advance(1)
    return GridResult(config, performance, supervisor_returns)


def _learn_both(
    world: GridWorld,
    table: np.ndarray,
    setting: GridSetting,
    counts: Sequence[int],
    horizon: int,
    seed: int,
) -> list[tuple[str, np.ndarray]]:
    """HC and RC on one environment; the same seeds give both the same first demonstration."""
    fitter = ClassifierFitter(world, setting.classifier, seed % 2**31)

    def supervisor() -> GridSupervisor:
        label_rng = np.random.default_rng(seed + 1)
        return GridSupervisor(world, table, horizon, setting.label_noise, label_rng)

    hc = learn_hc(supervisor(), fitter, counts, np.random.default_rng(seed))
    labeller = supervisor()
    rc = learn_dagger(
        labeller,
        GridRoller(world, horizon),
        labeller,
        fitter,
        initial_demos=1,
        iterations=counts[-1] - 1,
        rollouts_per_iteration=1,
        rng=np.random.default_rng(seed),
    )
    return [(name, _scores(world, cps, counts, horizon)) for name, cps in (("hc", hc), ("rc", rc))]


def _scores(
    world: GridWorld,
    checkpoints: Sequence[Checkpoint[Cell, Action]],
    counts: Sequence[int],
    horizon: int,
) -> np.ndarray:
    by_count = {c.n_demos: c.policy for c in checkpoints}
    cells = range(world.n_cells)
    return np.array(
        [
            expected_return(world, np.array([by_count[n].select_action(c) for c in cells]), horizon)
            for n in counts
        ]
    )


def write_outputs(result: GridResult, out: Path) -> dict[str, Path]:
    """gridworld.csv (mean ± SE per point) and gridworld.png (Fig. 2's three panels)."""
    csv_path = write_csv(out / "gridworld.csv", result.rows())
    x = np.array(result.config.demo_counts)
    panels = []
    for setting in result.config.settings:
        curves = []
        for algorithm in ("hc", "rc"):
            mean, se = columns_mean_se(result.performance[setting.name, algorithm])
            curves.append(Curve(algorithm.upper(), x, mean, se, COLOURS[algorithm], "-o"))
        panels.append(
            Panel(setting.title, "demonstrations", "normalised reward", curves, reference=1.0)
        )
    n = result.supervisor_returns.size
    png = save_panels(out / "gridworld.png", panels, f"Grid world, {n} environments (mean ± SE)")
    return {"csv": csv_path, "png": png}
