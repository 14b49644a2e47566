"""Section IV-B: RC can fail to converge when its rollouts reach states with other dynamics.

A 2-D point mass (double integrator, dt = 1, process noise w ~ N(0, 0.1 I)) drives from
(−15, −10) at rest to the origin in T = 35 steps. Its mass is 1 in region 1 and 4 in
region 2 (x > 12 and y > 12); the supervisor switches between the two infinite-horizon
LQR gains by region (the noise is additive and the state observed, so LQG's certainty-
equivalent controller *is* LQR). The robot fits one linear map u = G x by least squares.

HC only ever sees region 1, where the supervisor is linear, so least squares converges to
K₁. RC's early policies, fitted to one noisy demonstration, can overshoot into region 2;
its labels there come from K₂, and since region-2 states lie far from the origin they
carry great leverage in the fit. The resulting blend of K₁ and K₂ is too aggressive for
the unit mass, overshoots again, and RC keeps collecting region-2 labels.

Definitions and choices (the paper leaves them open):
- Costs Q = diag(1, 1, 0, 0) (position error only) and R = I for both regions.
- Labels carry Gaussian noise ε ~ N(0, σ² I), σ = 3 — the paper's label model
  ũ = π̃(x) + ε of section III — for HC and RC alike; the supervisor executes its exact
  control while demonstrating. Without label noise the supervisor is exactly linear in
  region 1, least squares recovers K₁ from a single demonstration, and neither method
  has anything left to learn: the experiment needs a supervisor that is imperfect.
- Performance = E[J(supervisor)] / E[J(robot)], J = Σ_{t<T} (xᵀQx + uᵀRu) + x_Tᵀ Q x_T,
  both estimated by Monte Carlo with the *same* noise draws (`eval_rollouts` per
  checkpoint and trial): 1.0 is the supervisor, a diverging policy tends to 0.

The outcome is bimodal, so its mean hides how: an RC trial either never trains on region-2
states and ends near the supervisor (like HC), or does and ends far below. The summary
states both modes (quantiles, the share of trials in the low mode, Sarle's bimodality
coefficient) and `pointmass_distribution.png` draws the per-trial final performance.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import scipy.linalg
from scipy import stats

from lfd_study.experiments.common import Advance, columns_mean_se, no_progress, spawn, write_csv
from lfd_study.experiments.plotting import COLOURS, Curve, Panel, save_panels
from lfd_study.learning.loops import (
    Aggregate,
    Checkpoint,
    LabelledTrajectory,
    Policy,
    learn_dagger,
    learn_hc,
)

State = np.ndarray
PointControl = np.ndarray


@dataclass(frozen=True)
class PointMassConfig:
    masses: tuple[float, float] = (1.0, 4.0)
    region_corner: float = 12.0
    start: tuple[float, float, float, float] = (-15.0, -10.0, 0.0, 0.0)
    horizon: int = 35
    process_noise_var: float = 0.1
    position_cost: float = 1.0
    velocity_cost: float = 0.0
    control_cost: float = 1.0
    label_noise_std: float = 3.0

    @property
    def q(self) -> np.ndarray:
        p, v = self.position_cost, self.velocity_cost
        return np.diag([p, p, v, v])

    @property
    def r(self) -> np.ndarray:
        return self.control_cost * np.eye(2)


def transition_matrix() -> np.ndarray:
    """A: positions advance by the velocities (dt = 1); velocities persist."""
    a = np.eye(4)
    a[0, 2] = a[1, 3] = 1.0
    return a


def control_matrix(mass: float) -> np.ndarray:
    """B: a force changes only the velocity, by f / m."""
    b = np.zeros((4, 2))
    b[2, 0] = b[3, 1] = 1.0 / mass
    return b


def lqr_gain(
    a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Infinite-horizon discrete LQR: K = (R + BᵀPB)⁻¹ BᵀPA with P from the DARE; u = −Kx."""
    p = scipy.linalg.solve_discrete_are(a, b, q, r)
    return np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a), p


class PointMass:
    """The two-region world, stepped one state at a time (loops) or in batches (evaluation)."""

    def __init__(self, config: PointMassConfig) -> None:
        self.config = config
        self.a = transition_matrix()
        self.b = np.stack([control_matrix(m) for m in config.masses])
        self.gains = np.stack([lqr_gain(self.a, b, config.q, config.r)[0] for b in self.b])
        self.noise_std = float(np.sqrt(config.process_noise_var))

    def region(self, states: np.ndarray) -> np.ndarray:
        """0 for region 1, 1 for region 2 (x > corner and y > corner); works on (..., 4)."""
        corner = self.config.region_corner
        return ((states[..., 0] > corner) & (states[..., 1] > corner)).astype(int)

    def supervisor(self, state: State) -> PointControl:
        return np.asarray(-self.gains[int(self.region(state))] @ state)

    def step(self, state: State, control: PointControl, rng: np.random.Generator) -> State:
        b = self.b[int(self.region(state))]
        return np.asarray(self.a @ state + b @ control + rng.normal(0.0, self.noise_std, 4))

    def roll(
        self, policy: Callable[[State], PointControl], rng: np.random.Generator
    ) -> list[State]:
        """States x_0 … x_{T-1} under `policy`."""
        state = np.array(self.config.start, dtype=float)
        states = []
        for _ in range(self.config.horizon):
            states.append(state)
            state = self.step(state, policy(state), rng)
        return states

    def batch_cost(
        self, gain: np.ndarray | None, noise: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Costs J and region-2 visits of rollouts of u = gain · x (None = the supervisor).

        `noise` is (rollouts, T, 4); passing the same array for the robot and the
        supervisor gives common random numbers, so their ratio is not swamped by noise.
        """
        q, r = self.config.q, self.config.r
        n = noise.shape[0]
        states = np.tile(np.array(self.config.start, dtype=float), (n, 1))
        cost = np.zeros(n)
        visited = np.zeros(n, dtype=bool)
        for t in range(self.config.horizon):
            region = self.region(states)
            visited |= region == 1
            if gain is None:
                controls = -np.einsum("nij,nj->ni", self.gains[region], states)
            else:
                controls = states @ gain.T
            cost += np.einsum("ni,ij,nj->n", states, q, states)
            cost += np.einsum("ni,ij,nj->n", controls, r, controls)
            velocity_change = np.einsum("nij,nj->ni", self.b[region], controls)
            states = states @ self.a.T + velocity_change + noise[:, t]
        cost += np.einsum("ni,ij,nj->n", states, q, states)
        return cost, visited


class LinearPolicy:
    """u = G x, the robot's policy class."""

    def __init__(self, gain: np.ndarray) -> None:
        self.gain = gain

    def reset(self) -> None:
        """A fixed gain: nothing to forget."""

    def select_action(self, state: State) -> PointControl:
        return np.asarray(self.gain @ state)


class LeastSquaresFitter:
    """Ordinary least squares over every labelled pair, from scratch (the paper).

    It also counts the region-2 states in the data it last fitted, the evidence for the
    mechanism: RC runs that stall are those whose aggregate holds region-2 labels.
    """

    def __init__(self, world: PointMass) -> None:
        self.world = world
        self.region2_pairs = 0

    def fit(
        self, data: Aggregate[State, PointControl], warm_start: Policy[State, PointControl] | None
    ) -> LinearPolicy:
        pairs = data.pairs()
        states = np.array([s for s, _ in pairs])
        controls = np.array([u for _, u in pairs])
        self.region2_pairs = int(self.world.region(states).sum())
        solution, *_ = np.linalg.lstsq(states, controls, rcond=None)
        return LinearPolicy(solution.T)


class NoisySupervisor:
    """HC demonstrator and RC labeller; labels are K-feedback plus N(0, σ² I)."""

    def __init__(self, world: PointMass, label_rng: np.random.Generator) -> None:
        self.world = world
        self.label_rng = label_rng

    def _labels(self, states: Sequence[State]) -> tuple[PointControl, ...]:
        sigma = self.world.config.label_noise_std
        return tuple(
            self.world.supervisor(s) + self.label_rng.normal(0.0, sigma, 2) for s in states
        )

    def demonstrate(
        self, count: int, rng: np.random.Generator
    ) -> list[LabelledTrajectory[State, PointControl]]:
        demos = []
        for _ in range(count):
            states = self.world.roll(self.world.supervisor, rng)
            demos.append(LabelledTrajectory(tuple(states), self._labels(states), "supervisor"))
        return demos

    def label(self, rollouts: Sequence[Sequence[State]]) -> list[tuple[PointControl, ...]]:
        return [self._labels(states) for states in rollouts]


class PointMassRoller:
    def __init__(self, world: PointMass) -> None:
        self.world = world

    def rollout(
        self, policy: Policy[State, PointControl], count: int, rng: np.random.Generator
    ) -> list[list[State]]:
        rollouts = []
        for _ in range(count):
            policy.reset()
            rollouts.append(self.world.roll(policy.select_action, rng))
        return rollouts


@dataclass(frozen=True)
class PointMassExperimentConfig:
    world: PointMassConfig = PointMassConfig()
    trials: int = 200
    iterations: int = 20
    """RC iterations after the first demonstration; HC gets the same number of demos."""
    eval_rollouts: int = 20

    @classmethod
    def quick(cls) -> PointMassExperimentConfig:
        return cls(trials=24, iterations=10, eval_rollouts=10)


@dataclass(frozen=True)
class PointMassResult:
    """Per trial × iteration: normalised performance and region-2 visit rate, per algorithm."""

    config: PointMassExperimentConfig
    performance: dict[str, np.ndarray]
    region2_rate: dict[str, np.ndarray]
    region2_pairs: dict[str, np.ndarray]
    """Per trial: region-2 states in the final training set."""
    gains: np.ndarray

    def rows(self) -> list[dict[str, object]]:
        rows: list[dict[str, object]] = []
        for algorithm, values in self.performance.items():
            mean, se = columns_mean_se(values)
            visit_mean, _ = columns_mean_se(self.region2_rate[algorithm])
            for k in range(values.shape[1]):
                rows.append(
                    {
                        "algorithm": algorithm,
                        "iteration": k,
                        "n_demos": k + 1,
                        "mean": float(mean[k]),
                        "se": float(se[k]),
                        "region2_rate": float(visit_mean[k]),
                        "n_trials": values.shape[0],
                    }
                )
        return rows

    def summary(self) -> dict[str, object]:
        out: dict[str, object] = {
            "trials": self.config.trials,
            "iterations": self.config.iterations,
            "lqr_gains": {
                "region1": self.gains[0].round(4).tolist(),
                "region2": self.gains[1].round(4).tolist(),
            },
        }
        for algorithm, values in self.performance.items():
            mean, se = columns_mean_se(values)
            visits, _ = columns_mean_se(self.region2_rate[algorithm])
            tainted = self.region2_pairs[algorithm] > 0
            final = values[:, -1]
            out[algorithm] = {
                "final_mean": round(float(mean[-1]), 4),
                "final_se": round(float(se[-1]), 4),
                "final_median": round(float(np.median(values[:, -1])), 4),
                "region2_rate_mean_over_iterations": round(float(visits.mean()), 4),
                "trials_trained_on_region2": round(float(tainted.mean()), 4),
                "final_mean_with_region2_data": _rounded_mean(final[tainted]),
                "final_mean_without_region2_data": _rounded_mean(final[~tainted]),
                "final_distribution": distribution(final),
            }
        return out


#: Sarle's bimodality coefficient above 5/9 (its value for a uniform distribution)
#: suggests two modes; a unimodal bell-shaped outcome is well below it. It also flags a
#: strongly skewed outcome with a few outliers (HC here: 2 of 200 trials below 0.5 give
#: b ≈ 0.88), so the verdict also asks each mode to hold `MIN_MODE_SHARE` of the trials.
BIMODALITY_THRESHOLD = 5.0 / 9.0
#: A final performance below this is the low mode (the supervisor scores 1.0).
LOW_MODE_BELOW = 0.5
MIN_MODE_SHARE = 0.05


def bimodality_coefficient(values: np.ndarray) -> float | None:
    """Sarle's b = (g² + 1) / (κ + 3(n−1)²/((n−2)(n−3))), sample skewness g and excess
    kurtosis κ (bias-corrected); None for fewer than 4 values or no spread."""
    n = values.size
    if n < 4 or float(np.ptp(values)) == 0.0:
        return None
    g = float(stats.skew(values, bias=False))
    k = float(stats.kurtosis(values, bias=False))
    return (g * g + 1.0) / (k + 3.0 * (n - 1) ** 2 / ((n - 2) * (n - 3)))


def distribution(values: np.ndarray) -> dict[str, object]:
    """Quantiles, the low mode's share and the bimodality coefficient of per-trial values."""
    q = np.quantile(values, [0.1, 0.25, 0.5, 0.75, 0.9])
    b = bimodality_coefficient(values)
    low = float(np.mean(values < LOW_MODE_BELOW))
    both_held = MIN_MODE_SHARE <= low <= 1.0 - MIN_MODE_SHARE
    return {
        "quantiles_10_25_50_75_90": [round(float(v), 4) for v in q],
        "low_mode_share": round(low, 4),
        "low_mode_below": LOW_MODE_BELOW,
        "bimodality_coefficient": None if b is None else round(b, 4),
        "bimodal": None if b is None else bool(b > BIMODALITY_THRESHOLD and both_held),
    }


def _rounded_mean(values: np.ndarray) -> float | None:
    return round(float(values.mean()), 4) if values.size else None


def run_pointmass(
    config: PointMassExperimentConfig, rng: np.random.Generator, advance: Advance = no_progress
) -> PointMassResult:
    """`trials` independent HC and RC runs sharing, per trial, their first demonstration."""
    world = PointMass(config.world)
    k = config.iterations
    performance = {a: np.zeros((config.trials, k + 1)) for a in ("hc", "rc")}
    visits = {a: np.zeros((config.trials, k + 1)) for a in ("hc", "rc")}
    region2_pairs = {a: np.zeros(config.trials, dtype=int) for a in ("hc", "rc")}
    for trial, trial_rng in enumerate(spawn(rng, config.trials)):
        seed = int(trial_rng.integers(2**63))
        fitters = {a: LeastSquaresFitter(world) for a in ("hc", "rc")}
        hc = learn_hc(
            NoisySupervisor(world, np.random.default_rng(seed + 1)),
            fitters["hc"],
            range(1, k + 2),
            np.random.default_rng(seed),
        )
        labeller = NoisySupervisor(world, np.random.default_rng(seed + 1))
        rc = learn_dagger(
            labeller,
            PointMassRoller(world),
            labeller,
            fitters["rc"],
            initial_demos=1,
            iterations=k,
            rollouts_per_iteration=1,
            rng=np.random.default_rng(seed),
        )
        noise = trial_rng.normal(
            0.0, world.noise_std, (config.eval_rollouts, config.world.horizon, 4)
        )
        supervisor_cost = world.batch_cost(None, noise)[0].mean()
        for algorithm, checkpoints in (("hc", hc), ("rc", rc)):
            region2_pairs[algorithm][trial] = fitters[algorithm].region2_pairs
            for i, checkpoint in enumerate(checkpoints):
                cost, visited = world.batch_cost(_gain(checkpoint), noise)
                performance[algorithm][trial, i] = supervisor_cost / cost.mean()
                visits[algorithm][trial, i] = visited.mean()
        advance(1)
    return PointMassResult(config, performance, visits, region2_pairs, world.gains)


def _gain(checkpoint: Checkpoint[State, PointControl]) -> np.ndarray:
    policy = checkpoint.policy
    if not isinstance(policy, LinearPolicy):
        raise TypeError(f"expected a LinearPolicy, got {type(policy).__name__}")
    return policy.gain


def write_outputs(result: PointMassResult, out: Path) -> dict[str, Path]:
    """pointmass.csv and pointmass.png (performance and region-2 visits vs iterations)."""
    csv_path = write_csv(out / "pointmass.csv", result.rows())
    x = np.arange(result.config.iterations + 1)
    perf, visit = [], []
    for algorithm in ("hc", "rc"):
        mean, se = columns_mean_se(result.performance[algorithm])
        perf.append(Curve(algorithm.upper(), x, mean, se, COLOURS[algorithm], "-o"))
        mean, se = columns_mean_se(result.region2_rate[algorithm])
        visit.append(Curve(algorithm.upper(), x, mean, se, COLOURS[algorithm], "-o"))
    panels = [
        Panel("Performance", "iteration", "J(supervisor) / J(robot)", perf, reference=1.0),
        Panel("Evaluation rollouts entering region 2", "iteration", "fraction", visit),
    ]
    title = f"Point mass, {result.config.trials} trials (mean ± SE)"
    return {
        "csv": csv_path,
        "png": save_panels(out / "pointmass.png", panels, title),
        "distribution_png": distribution_figure(result, out / "pointmass_distribution.png"),
    }


def distribution_figure(result: PointMassResult, path: Path) -> Path:
    """Per-trial final performance: HC vs RC, and RC split by whether it trained on
    region-2 states — the two modes the mean averages over."""
    path.parent.mkdir(parents=True, exist_ok=True)
    bins = np.linspace(0.0, 1.05, 43)
    fig, axes = plt.subplots(1, 2, figsize=(9.2, 3.8), sharey=True)
    clip = {a: np.clip(result.performance[a][:, -1], 0.0, 1.05) for a in ("hc", "rc")}
    for algorithm in ("hc", "rc"):
        axes[0].hist(
            clip[algorithm],
            bins=bins,
            alpha=0.6,
            color=COLOURS[algorithm],
            label=f"{algorithm.upper()} (median {np.median(clip[algorithm]):.3f})",
        )
    axes[0].set_title("Final performance per trial")
    tainted = result.region2_pairs["rc"] > 0
    axes[1].hist(
        [clip["rc"][~tainted], clip["rc"][tainted]],
        bins=bins,
        stacked=True,
        color=[COLOURS["rc"], "tab:red"],
        label=[
            f"RC, no region-2 data ({int((~tainted).sum())})",
            f"RC, trained on region 2 ({int(tainted.sum())})",
        ],
    )
    axes[1].set_title("RC by training data")
    for ax in axes:
        ax.axvline(1.0, color="grey", linestyle=":")
        ax.set_xlabel("J(supervisor) / J(robot)")
        ax.legend(fontsize="small")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("trials")
    fig.suptitle(f"Point mass: distribution of the final outcome, {result.config.trials} trials")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
