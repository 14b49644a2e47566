"""Section V: the DAG where RC locks onto the wrong policy and HC does not.

The environment of the theorem's proof: a depth-3 binary DAG entered at the root, the
policy class of the two constant policies {L, R}, a supervisor greedy in the edge rewards
and the 0/1 loss, so fitting a policy is a majority vote over all labels. Taking L at the
root slips to the right child with probability μ = 1/4; every other move is deterministic.
The supervisor says L at the root and in the left subtree, R in the right subtree, so a
demonstration's labels are {L, L, L} (probability 1 − μ) or {L, R, R} (probability μ), and
a rollout of R is always labelled {L, R, R}.

With Z of the m initial demonstrations being {L, R, R}, R wins the vote iff 2Z > 3m − 2Z,
i.e. Z > 3m/4. Once R wins, every RC rollout adds one L and two R labels, so R keeps
winning forever; HC's demonstrations keep their 3 − 2μ : 2μ ratio and converge to L.

Tie rule: a tied vote goes to L (the supervisor's root action). With it, the event
"θ_RC after the m demonstrations is R" is exactly {Z > 3m/4}, whose probability is the
theorem's binomial tail; ties therefore never inflate RC's failure rate.

That tail is the probability of the *first* vote only, a lower bound on RC's final failure:
an L policy's rollouts are demonstrations too and can still tip the vote later. The figure
and the summary therefore compare the measured final rates with the exact final
probabilities (`exact_rc_failure`, and the binomial tail at m + K demonstrations for HC),
and show the first-vote tail as the theorem's bound beside them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.stats import binom, norm

from lfd_study.experiments.common import Advance, no_progress, spawn, write_csv
from lfd_study.experiments.plotting import COLOURS, Curve, Panel, save_panels
from lfd_study.learning.loops import (
    Aggregate,
    LabelledTrajectory,
    Policy,
    learn_dagger,
    learn_hc,
)

Node = str
"""The path from the root: "" is the root, "LR" its left child's right child."""
Action = Literal["L", "R"]
DEPTH = 3
ROOT: Node = ""


def edge_reward(node: Node, action: Action) -> float:
    """Rewards on the DAG's branches: L pays at the root and on the left, R on the right.

    Following L everywhere earns 1 + 2 + 2 = 5 unless the root slips (then 0); R earns
    0 + 1 + 1 = 2, so θ* = L whenever (1 − μ) · 5 > 2.
    """
    if node == ROOT:
        return 1.0 if action == "L" else 0.0
    if node[0] == "L":
        return 2.0 if action == "L" else 0.0
    return 1.0 if action == "R" else 0.0


def supervisor(state: Node) -> Action:
    """Greedy in the immediate edge reward (a tie would go to L)."""
    return "L" if edge_reward(state, "L") >= edge_reward(state, "R") else "R"


def step(node: Node, action: Action, mu: float, rng: np.random.Generator) -> Node:
    """φ(x, θ), except that L at the root reaches the right child with probability μ."""
    if node == ROOT and action == "L" and rng.random() < mu:
        return "R"
    return node + action


def roll(policy: Callable[[Node], Action], mu: float, rng: np.random.Generator) -> list[Node]:
    """The three decision states x_0, x_1, x_2 (the leaf x_3 takes no action)."""
    node = ROOT
    states = []
    for _ in range(DEPTH):
        states.append(node)
        node = step(node, policy(node), mu, rng)
    return states


def expected_loss(theta: Action, mu: float) -> float:
    """E_{p(τ|θ)} J(θ): the proof's 2μ for L and 1 for R."""
    if theta == "L":
        return (1.0 - mu) * 0.0 + mu * 2.0
    return 1.0


class ConstantPolicy:
    def __init__(self, action: Action) -> None:
        self.action: Action = action

    def reset(self) -> None:
        """Constant: nothing to forget."""

    def select_action(self, state: Node) -> Action:
        return self.action


class MajorityFitter:
    """argmin of the 0/1 loss over {L, R} = the majority label; ties → L."""

    def fit(
        self, data: Aggregate[Node, Action], warm_start: Policy[Node, Action] | None
    ) -> ConstantPolicy:
        r = sum(t.controls.count("R") for t in data.trajectories)
        left = sum(t.controls.count("L") for t in data.trajectories)
        return ConstantPolicy("R" if r > left else "L")


class DagSupervisor:
    """Demonstrates (the supervisor drives) and labels robot rollouts, noise-free."""

    def __init__(self, mu: float) -> None:
        self.mu = mu

    def demonstrate(
        self, count: int, rng: np.random.Generator
    ) -> list[LabelledTrajectory[Node, Action]]:
        demos: list[LabelledTrajectory[Node, Action]] = []
        for _ in range(count):
            states = roll(supervisor, self.mu, rng)
            demos.append(LabelledTrajectory(tuple(states), self._labels(states), "supervisor"))
        return demos

    def label(self, rollouts: Sequence[Sequence[Node]]) -> list[tuple[Action, ...]]:
        return [self._labels(states) for states in rollouts]

    @staticmethod
    def _labels(states: Sequence[Node]) -> tuple[Action, ...]:
        return tuple(supervisor(s) for s in states)


class DagRoller:
    def __init__(self, mu: float) -> None:
        self.mu = mu

    def rollout(
        self, policy: Policy[Node, Action], count: int, rng: np.random.Generator
    ) -> list[list[Node]]:
        rollouts = []
        for _ in range(count):
            policy.reset()
            rollouts.append(roll(policy.select_action, self.mu, rng))
        return rollouts


def binomial_tail(m: int, mu: float) -> float:
    """P(Binomial(m, μ) > 3m/4): the probability RC's first vote is R (ties → L)."""
    return float(binom.sf(math.floor(3 * m / 4), m, mu))


def slud_bound(m: int, mu: float) -> float:
    """Slud's Gaussian lower bound on that tail: Φ̄((⌊3m/4⌋ + 1 − μm) / √(mμ(1 − μ)))."""
    return float(norm.sf((math.floor(3 * m / 4) + 1 - mu * m) / math.sqrt(m * mu * (1 - mu))))


def paper_bound(m: int) -> float:
    """The proof's further bound at μ = 1/4: Φ̄((m + 2) / √(3m/4))."""
    return float(norm.sf((m + 2) / math.sqrt(3 * m / 4)))


def exact_rc_failure(m: int, mu: float, iterations: int) -> float:
    """P(θ_RC = R after `iterations` rollouts), by dynamic programming on the vote margin.

    Margin M = #R − #L labels: a demonstration or an L-rollout adds +1 ({L,R,R}, prob. μ)
    or −3 ({L,L,L}); an R-rollout always adds +1. The policy is R iff M > 0.
    """
    margins: dict[int, float] = {}
    for z in range(m + 1):
        margins[4 * z - 3 * m] = margins.get(4 * z - 3 * m, 0.0) + float(binom.pmf(z, m, mu))
    for _ in range(iterations):
        following: dict[int, float] = {}
        for margin, p in margins.items():
            if margin > 0:
                following[margin + 1] = following.get(margin + 1, 0.0) + p
            else:
                following[margin + 1] = following.get(margin + 1, 0.0) + p * mu
                following[margin - 3] = following.get(margin - 3, 0.0) + p * (1 - mu)
        margins = following
    return sum(p for margin, p in margins.items() if margin > 0)


@dataclass(frozen=True)
class DagExperimentConfig:
    mu: float = 0.25
    max_initial_demos: int = 20
    seeds: int = 2000
    iterations: int = 20
    """RC rollouts after the m demonstrations; HC receives m + iterations demonstrations."""

    @classmethod
    def quick(cls) -> DagExperimentConfig:
        return cls(max_initial_demos=8, seeds=300, iterations=10)


@dataclass(frozen=True)
class DagResult:
    config: DagExperimentConfig
    rc_initial_wrong: np.ndarray
    """(m, seeds): RC's policy right after the m demonstrations is R."""
    rc_final_wrong: np.ndarray
    hc_final_wrong: np.ndarray

    @property
    def ms(self) -> np.ndarray:
        return np.arange(1, self.config.max_initial_demos + 1)

    def rows(self) -> list[dict[str, float]]:
        """One row per m: measured rates (with binomial SE) next to the theory's values."""
        mu, k, n = self.config.mu, self.config.iterations, self.config.seeds
        rows: list[dict[str, float]] = []
        for i, m in enumerate(self.ms):
            m = int(m)
            rc, hc = self.rc_final_wrong[i].mean(), self.hc_final_wrong[i].mean()
            rows.append(
                {
                    "m": m,
                    "seeds": n,
                    "rc_initial_wrong": float(self.rc_initial_wrong[i].mean()),
                    "rc_final_wrong": float(rc),
                    "rc_final_wrong_se": float(math.sqrt(rc * (1 - rc) / n)),
                    "hc_final_wrong": float(hc),
                    "hc_final_wrong_se": float(math.sqrt(hc * (1 - hc) / n)),
                    "binomial_tail": binomial_tail(m, mu),
                    "slud_bound": slud_bound(m, mu),
                    "paper_bound": paper_bound(m) if mu == 0.25 else float("nan"),
                    "rc_final_wrong_exact": exact_rc_failure(m, mu, k),
                    "hc_final_wrong_exact": binomial_tail(m + k, mu),
                }
            )
        return rows

    def summary(self) -> dict[str, object]:
        rows = self.rows()
        keys = (
            "rc_initial_wrong",
            "rc_final_wrong",
            "rc_final_wrong_exact",
            "hc_final_wrong",
            "hc_final_wrong_exact",
            "binomial_tail",
            "slud_bound",
        )
        return {
            "mu": self.config.mu,
            "seeds": self.config.seeds,
            "iterations": self.config.iterations,
            "tie_rule": "ties go to L",
            "by_m": {str(row["m"]): {k: round(row[k], 5) for k in keys} for row in rows},
            "hc_failures_total": int(self.hc_final_wrong.sum()),
        }


def run_dag(
    config: DagExperimentConfig, rng: np.random.Generator, advance: Advance = no_progress
) -> DagResult:
    """For each m and seed: RC from m demonstrations and HC with the same first m."""
    shape = (config.max_initial_demos, config.seeds)
    rc_initial, rc_final, hc_final = (
        np.zeros(shape, bool),
        np.zeros(shape, bool),
        np.zeros(shape, bool),
    )
    sup, roller, fitter = DagSupervisor(config.mu), DagRoller(config.mu), MajorityFitter()
    for i, m_rng in enumerate(spawn(rng, config.max_initial_demos)):
        m = i + 1
        for j, seed in enumerate(m_rng.integers(2**63, size=config.seeds)):
            rc = learn_dagger(
                sup,
                roller,
                sup,
                fitter,
                initial_demos=m,
                iterations=config.iterations,
                rollouts_per_iteration=1,
                rng=np.random.default_rng(seed),
            )
            hc = learn_hc(sup, fitter, [m + config.iterations], np.random.default_rng(seed))
            rc_initial[i, j] = _is_r(rc[0].policy)
            rc_final[i, j] = _is_r(rc[-1].policy)
            hc_final[i, j] = _is_r(hc[-1].policy)
        advance(1)
    return DagResult(config, rc_initial, rc_final, hc_final)


def _is_r(policy: Policy[Node, Action]) -> bool:
    return policy.select_action(ROOT) == "R"


def write_outputs(result: DagResult, out: Path) -> dict[str, Path]:
    """dag.csv and dag.png (failure rates next to the theorem's bounds)."""
    rows = result.rows()
    csv_path = write_csv(out / "dag.csv", rows)
    x = result.ms

    def column(key: str) -> np.ndarray:
        return np.array([row[key] for row in rows])

    curves = [
        Curve(
            "RC wrong (final)",
            x,
            column("rc_final_wrong"),
            column("rc_final_wrong_se"),
            COLOURS["rc"],
            "-o",
        ),
        Curve(
            "HC wrong (final)",
            x,
            column("hc_final_wrong"),
            column("hc_final_wrong_se"),
            COLOURS["hc"],
            "-o",
        ),
        Curve("RC exact (final)", x, column("rc_final_wrong_exact"), None, COLOURS["rc"], "--"),
        Curve("HC exact (final)", x, column("hc_final_wrong_exact"), None, COLOURS["hc"], "--"),
        Curve(
            "first-vote tail P(Bin(m, μ) > 3m/4)", x, column("binomial_tail"), None, "black", ":"
        ),
        Curve("Slud bound", x, column("slud_bound"), None, "grey", ":"),
    ]
    title = f"μ = {result.config.mu}, {result.config.iterations} RC iterations"
    panels = [
        Panel(title, "initial demonstrations m", "P(converges to R ≠ θ*)", curves),
        Panel(
            title + " (log scale)", "initial demonstrations m", "probability", curves, yscale="log"
        ),
    ]
    suptitle = f"DAG counter-example, {result.config.seeds} seeds per m (mean ± SE)"
    return {"csv": csv_path, "png": save_panels(out / "dag.png", panels, suptitle)}
