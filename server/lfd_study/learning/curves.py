"""The paper's learning curves offline (Fig. 6): synthetic supervisors, HC vs RC.

For each of S synthetic supervisors (the scripted supervisor with a noise model and its
own training-state stream):

- HC: demonstrations 1–60 by the supervisor; policies at 20, 40 and 60.
- RC: the same first 20 demonstrations (and so the same 20-demo policy, trained once),
  then K = 2 DAgger iterations of n = 20 rollouts, labelled retroactively through the RC
  noise model; policies at 40 and 60. RC's rollouts start from the same initial states as
  HC's demonstrations 21–60, so the comparison is paired.

Every policy is evaluated on the 30 held-out states; the surrogate loss (Table 1) is
measured on each policy's own held-out validation trajectories, as the paper held out
trajectories of each participant's data set.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lfd_study.learning.dataset import Dataset
from lfd_study.learning.evaluation import evaluate_policy, surrogate_loss_physical
from lfd_study.learning.loops import (
    Aggregate,
    Checkpoint,
    LabelledTrajectory,
    Policy,
    Retrain,
    learn_dagger,
    learn_hc,
)
from lfd_study.learning.observations import StatePolicy
from lfd_study.learning.singulation import (
    CnnFitter,
    Control,
    PolicyFitter,
    PolicyRoller,
    SupervisorDemonstrator,
    SupervisorLabeller,
    TrainingStateStream,
)
from lfd_study.learning.training import TrainingProgress, torch_threads, validation_split
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.state import SceneState
from lfd_study.supervisors import (
    GaussianLabelNoise,
    LabelNoise,
    RandomLabelNoise,
    RetroactiveLabelNoise,
    ScriptedSupervisor,
)


def make_noise(spec: str, rng: np.random.Generator) -> LabelNoise | None:
    """`none`, `gaussian:STD`, `random:P` or `retro:ANGLE_RAD,SHRINK,MISSING_P`."""
    kind, _, args = spec.strip().partition(":")
    try:
        values = [float(v) for v in args.split(",")] if args else []
    except ValueError:
        raise ValueError(f"bad noise spec {spec!r}: arguments must be numbers") from None
    if kind == "none" and not values:
        return None
    if kind == "gaussian" and len(values) == 1:
        return GaussianLabelNoise(values[0], rng)
    if kind == "random" and len(values) == 1:
        return RandomLabelNoise(values[0], rng)
    if kind == "retro" and len(values) == 3:
        return RetroactiveLabelNoise(values[0], values[1], values[2], rng)
    raise ValueError(
        f"bad noise spec {spec!r}: use none, gaussian:STD, random:P or retro:ANGLE,SHRINK,MISSING"
    )


@dataclass(frozen=True)
class CurveSettings:
    """What `lfd-study learn-curve` runs (the paper's m = 20, K = 2, n = 20)."""

    supervisors: int = 3
    initial_demos: int = 20
    iterations: int = 2
    rollouts_per_iteration: int = 20
    preset: str = "fast"
    hc_noise: str = "gaussian:0.1"
    rc_noise: str = "gaussian:0.1"
    beta: float = 0.0
    retrain: Retrain = "scratch"
    seed: int = 0
    threads: int | None = 1

    def __post_init__(self) -> None:
        if self.supervisors < 1 or self.initial_demos < 1 or self.rollouts_per_iteration < 1:
            raise ValueError("supervisors, initial_demos and rollouts must be ≥ 1")
        if self.iterations < 0:
            raise ValueError("iterations must be ≥ 0")
        for spec in (self.hc_noise, self.rc_noise):
            make_noise(spec, np.random.default_rng(0))

    @property
    def demo_counts(self) -> list[int]:
        m, n = self.initial_demos, self.rollouts_per_iteration
        return [m + k * n for k in range(self.iterations + 1)]


@dataclass(frozen=True)
class CurvePoint:
    """One policy of one supervisor's curve."""

    supervisor: int
    algorithm: Literal["hc", "rc"]
    n_demos: int
    n_pairs: int
    success_rate: float
    n_successes: int
    n_states: int
    mean_steps_to_success: float | None
    translation_mm: float
    rotation_rad: float
    epochs: int
    train_seconds: float


EventCallback = Callable[[str, int, int], None]
"""(description, checkpoints done, checkpoints in all): drives a progress bar."""


class _SharedFirstFit(PolicyFitter):
    """Fits once per exact list of trajectories, so HC and RC share the m-demo policy.

    Fitting is deterministic in (data, preset, seed), so reusing the policy is what
    retraining would give, minus the time.
    """

    def __init__(self, inner: PolicyFitter) -> None:
        self.__dict__.update(inner.__dict__)
        self._fits: dict[tuple[int, ...], tuple[list[object], StatePolicy, Dataset]] = {}

    def fit(
        self,
        data: Aggregate[SceneState, Control],
        warm_start: Policy[SceneState, Control] | None,
    ) -> StatePolicy:
        key = tuple(id(t) for t in data.trajectories)
        hit = self._fits.get(key)
        if warm_start is None and hit is not None:
            self.last_dataset = hit[2]
            return hit[1]
        policy = super().fit(data, warm_start)
        if warm_start is None and self.last_dataset is not None:
            self._fits[key] = (list(data.trajectories), policy, self.last_dataset)
        return policy


class _Recording:
    """Keeps the HC demonstrations so that RC can start from the same first m."""

    def __init__(self, demonstrator: SupervisorDemonstrator) -> None:
        self.demonstrator = demonstrator
        self.demos: list[LabelledTrajectory[SceneState, Control]] = []

    def demonstrate(
        self, count: int, rng: np.random.Generator
    ) -> list[LabelledTrajectory[SceneState, Control]]:
        demos = self.demonstrator.demonstrate(count, rng)
        self.demos.extend(demos)
        return demos


def run_learning_curves(
    settings: CurveSettings,
    config: WorldConfig | None = None,
    on_event: EventCallback | None = None,
) -> list[CurvePoint]:
    """All supervisors' HC and RC curves, in order of completion.

    Torch runs with `settings.threads` threads throughout (training and evaluation).
    """
    with torch_threads(settings.threads):
        return _run(settings, WorldConfig() if config is None else config, on_event)


def _run(
    settings: CurveSettings, config: WorldConfig, on_event: EventCallback | None
) -> list[CurvePoint]:
    counts = settings.demo_counts
    per_supervisor = 2 * len(counts)
    total = per_supervisor * settings.supervisors
    points: list[CurvePoint] = []

    def event(text: str) -> None:
        if on_event is not None:
            on_event(text, len(points), total)

    for s in range(settings.supervisors):
        stream_seed = settings.seed * 1000 + s
        noise_seed = np.random.SeedSequence([settings.seed, s])
        hc_rng, rc_rng, loop_rng = (np.random.default_rng(q) for q in noise_seed.spawn(3))
        supervisor = ScriptedSupervisor(config)
        phase = [""]

        def training(p: TrainingProgress, phase: list[str] = phase) -> None:
            event(f"{phase[0]} training, epoch {p.epoch}/{p.max_epochs}")

        fitter = _SharedFirstFit(
            CnnFitter(
                config,
                settings.preset,
                seed=stream_seed,
                threads=settings.threads,
                progress=training,
            )
        )

        def record(
            checkpoint: Checkpoint[SceneState, Control], s: int = s, fitter: PolicyFitter = fitter
        ) -> None:
            policy = checkpoint.policy
            assert isinstance(policy, StatePolicy)
            event(f"supervisor {s + 1}: evaluating {checkpoint.algorithm} @ {checkpoint.n_demos}")
            points.append(_point(s, checkpoint, policy, fitter, config))
            event(f"supervisor {s + 1}: {checkpoint.algorithm} @ {checkpoint.n_demos} done")

        demonstrator = SupervisorDemonstrator(
            config,
            supervisor,
            TrainingStateStream(config, stream_seed),
            make_noise(settings.hc_noise, hc_rng),
        )
        phase[0] = f"supervisor {s + 1}: HC"
        event(f"{phase[0]} demonstrations")
        recording = _Recording(demonstrator)
        learn_hc(recording, fitter, counts, loop_rng, on_checkpoint=record)
        phase[0] = f"supervisor {s + 1}: RC"
        event(f"{phase[0]} rollouts and labels")
        initial = Aggregate(list(recording.demos[: settings.initial_demos]))
        learn_dagger(
            demonstrator,
            PolicyRoller(config, TrainingStateStream(config, stream_seed, settings.initial_demos)),
            SupervisorLabeller(supervisor, make_noise(settings.rc_noise, rc_rng)),
            fitter,
            initial_demos=settings.initial_demos,
            iterations=settings.iterations,
            rollouts_per_iteration=settings.rollouts_per_iteration,
            rng=loop_rng,
            beta=settings.beta,
            expert=supervisor.act if settings.beta > 0 else None,
            retrain=settings.retrain,
            initial=initial,
            on_checkpoint=record,
        )
    event("done")
    return points


def _point(
    supervisor: int,
    checkpoint: Checkpoint[SceneState, Control],
    policy: StatePolicy,
    fitter: PolicyFitter,
    config: WorldConfig,
) -> CurvePoint:
    result = evaluate_policy(policy.policy, config)
    meta = policy.policy.metadata
    translation = rotation = math.nan
    if fitter.last_dataset is not None:
        _, held_out = validation_split(fitter.last_dataset, fitter.preset, meta.seed)
        if held_out is not None:
            loss = surrogate_loss_physical(policy.policy, held_out, config.bounds)
            translation, rotation = loss.translation_mm, loss.rotation_rad
    return CurvePoint(
        supervisor=supervisor,
        algorithm=checkpoint.algorithm,
        n_demos=checkpoint.n_demos,
        n_pairs=checkpoint.n_pairs,
        success_rate=result.success_rate,
        n_successes=result.n_successes,
        n_states=result.n_states,
        mean_steps_to_success=result.mean_steps_to_success,
        translation_mm=translation,
        rotation_rad=rotation,
        epochs=meta.epochs,
        train_seconds=meta.train_seconds,
    )


def summarise(points: Sequence[CurvePoint]) -> list[dict[str, Any]]:
    """Mean ± standard error over supervisors, per algorithm and demonstration count."""
    groups: dict[tuple[str, int], list[CurvePoint]] = {}
    for p in points:
        groups.setdefault((p.algorithm, p.n_demos), []).append(p)
    out = []
    for (algorithm, n_demos), group in sorted(groups.items()):
        out.append(
            {
                "algorithm": algorithm,
                "n_demos": n_demos,
                "n_supervisors": len(group),
                **_mean_se("success", [p.success_rate for p in group]),
                **_mean_se("translation_mm", [p.translation_mm for p in group]),
                **_mean_se("rotation_rad", [p.rotation_rad for p in group]),
            }
        )
    return out


def _mean_se(name: str, values: Sequence[float]) -> dict[str, float]:
    arr = np.asarray([v for v in values if not math.isnan(v)], dtype=np.float64)
    mean = float(arr.mean()) if arr.size else math.nan
    se = float(arr.std(ddof=1) / math.sqrt(arr.size)) if arr.size > 1 else 0.0
    return {f"{name}_mean": mean, f"{name}_se": se}


def write_csv(points: Sequence[CurvePoint], path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=[f.name for f in fields(CurvePoint)])
        writer.writeheader()
        for p in points:
            writer.writerow(asdict(p))
    return path


def plot_curves(summary: Sequence[dict[str, Any]], path: Path, title: str) -> Path:
    """Success vs demonstrations, HC and RC, mean ± standard error (the paper's Fig. 6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.0), dpi=120)
    styles = {
        "hc": ("HC (teleoperation)", "tab:blue", "o"),
        "rc": ("RC (DAgger)", "tab:orange", "s"),
    }
    for algorithm, (label, colour, marker) in styles.items():
        rows = [r for r in summary if r["algorithm"] == algorithm]
        if not rows:
            continue
        x = [r["n_demos"] for r in rows]
        y = [r["success_mean"] for r in rows]
        e = [r["success_se"] for r in rows]
        ax.errorbar(x, y, yerr=e, label=label, color=colour, marker=marker, capsize=4, lw=1.8)
    ax.set_xlabel("demonstrations")
    ax.set_ylabel("success on 30 held-out states")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xticks(sorted({r["n_demos"] for r in summary}))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_summary(
    settings: CurveSettings, points: Sequence[CurvePoint], seconds: float, path: Path
) -> dict[str, Any]:
    summary = {
        "settings": asdict(settings),
        "wall_seconds": seconds,
        "curves": summarise(points),
        "points": [asdict(p) for p in points],
    }
    path.write_text(json.dumps(summary, indent=2, default=str))
    return summary


def timed(
    settings: CurveSettings, config: WorldConfig | None, on_event: EventCallback | None
) -> tuple[list[CurvePoint], float]:
    started = time.perf_counter()
    points = run_learning_curves(settings, config, on_event)
    return points, time.perf_counter() - started
