"""The paper's learning curves offline (Fig. 6): synthetic supervisors, HC vs RC.

For each of S synthetic supervisors (the scripted supervisor with a noise model and its
own training-state stream):

- HC: demonstrations 1–60 by the supervisor; policies at 20, 40 and 60.
- RC: the same first 20 demonstrations (and so the same 20-demo policy, trained once),
  then K = 2 DAgger iterations of n = 20 rollouts, labelled retroactively through the RC
  noise model; policies at 40 and 60. RC's rollouts start from the same initial states as
  HC's demonstrations 21–60, so the comparison is paired.
- HG (`arms` includes "hg"): the same 20, then K rounds of n rollouts of θ_k gated by the
  synthetic intervention participant (`supervisors.intervention`, `learning.hg_dagger`),
  from the same initial states as RC's; each HG point carries the take-over rate and mean
  length of the rollouts added last.

Every policy is evaluated on the 30 held-out states. The surrogate loss is reported three
ways: Table I's, on the test split of each policy's own trajectories (10 of 60, never
trained or selected on, as the paper held out trajectories of each participant's data
set), and on two common test sets (`reference.py`): supervisor demonstrations from
reserved states, and the supervisor's labels of the states the policy itself visits. The
diagnostics of `diagnostics.py` (stalled steps, retreat labels, label conflicts) come with
each point. The supervisor is `planning` (`ScriptedSupervisor`, re-plans every state) or
`committed` (`CommittedSupervisor`, never retreats).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Protocol

import numpy as np

from lfd_study.learning.curve_supervisors import (
    SUPERVISORS,
    SupervisorKind,
    make_noise,
    make_supervisor,
)
from lfd_study.learning.dataset import Dataset
from lfd_study.learning.diagnostics import label_conflicts, retreat_fraction, stalled_steps
from lfd_study.learning.evaluation import surrogate_loss_physical
from lfd_study.learning.hg_dagger import (
    IterationInterventions,
    SyntheticIntervener,
    learn_hg_dagger,
)
from lfd_study.learning.loops import (
    Aggregate,
    Checkpoint,
    LabelledTrajectory,
    Retrain,
    learn_dagger,
    learn_hc,
)
from lfd_study.learning.loops import Policy as AnyPolicy
from lfd_study.learning.observations import StatePolicy
from lfd_study.learning.presets import PolicyConfig
from lfd_study.learning.reference import (
    REFERENCE_STREAM,
    SELECTION_STREAM,
    ReferenceDemos,
    visited_loss,
)
from lfd_study.learning.singulation import (
    CnnFitter,
    PolicyRoller,
    SupervisorDemonstrator,
    SupervisorLabeller,
    TrainingStateStream,
    lockstep,
)
from lfd_study.learning.training import ProgressCallback, TrainingProgress, splits, torch_threads
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import held_out_states
from lfd_study.sim.rollout import Control, Policy, rollout_batch
from lfd_study.sim.state import SceneState
from lfd_study.supervisors.intervention import InterventionParams

Arm = Literal["hc", "rc", "hg"]
ARMS: tuple[Arm, ...] = ("hc", "rc", "hg")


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
    supervisor: SupervisorKind = "planning"
    seed: int = 0
    threads: int | None = 1
    #: Every how many visited states the supervisor labels for the visited-states loss.
    visited_stride: int = 5
    #: Which curves to draw, in this order; HG's take-overs follow `intervention`, and its
    #: human's commands `hc_noise` (the person teleoperates while holding the button).
    arms: tuple[Arm, ...] = ("hc", "rc")
    intervention: InterventionParams = field(default_factory=InterventionParams)

    def __post_init__(self) -> None:
        if not self.arms or len(set(self.arms)) != len(self.arms) or set(self.arms) - set(ARMS):
            raise ValueError(f"arms must be distinct members of {ARMS}, got {self.arms}")
        if self.supervisor not in SUPERVISORS:
            raise ValueError(f"unknown supervisor {self.supervisor!r}; use one of {SUPERVISORS}")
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
    algorithm: Arm
    n_demos: int
    n_pairs: int
    success_rate: float
    n_successes: int
    n_states: int
    mean_steps_to_success: float | None
    translation_mm: float
    rotation_rad: float
    reference_translation_mm: float
    reference_rotation_rad: float
    visited_translation_mm: float
    visited_rotation_rad: float
    stalled_steps: int
    retreat_fraction: float
    near_pairs: int
    conflict_fraction: float
    epochs: int
    train_seconds: float
    #: HG only: share of steps the person drove, and mean take-over length (steps), in the
    #: rollouts added last (θ_{k-1}'s); None for other arms and HG's first policy.
    intervention_rate: float | None = None
    intervention_mean_steps: float | None = None


EventCallback = Callable[[str, int, int], None]
"""(description, checkpoints done, checkpoints in all): drives a progress bar."""


class CurveFitter(Protocol):
    """What the curve runner needs of a fitter (`PolicyFitter`, or an ablation's variant)."""

    preset: Any
    seed: int
    last_dataset: Dataset | None

    def signature(self) -> str: ...

    def fit(
        self,
        data: Aggregate[SceneState, Control],
        warm_start: AnyPolicy[SceneState, Control] | None,
    ) -> AnyPolicy[SceneState, Control]: ...


FitCache = dict[
    tuple[int, ...],
    tuple[
        list[LabelledTrajectory[SceneState, Control]],
        AnyPolicy[SceneState, Control],
        Dataset | None,
    ],
]
FitterFactory = Callable[
    [WorldConfig, int, ProgressCallback, Aggregate[SceneState, Control] | None], CurveFitter
]


class _SharedFirstFit:
    """Fits once per exact list of trajectories, so HC and RC share the m-demo policy.

    Fitting is deterministic in (data, fitter signature), so reusing the policy is what
    retraining would give, minus the time. `fits` may be shared between runs whose
    fitters have the same signature (`lfd-study ablate`).
    """

    def __init__(self, inner: CurveFitter, fits: FitCache | None = None) -> None:
        self.inner = inner
        self.preset = inner.preset
        self.seed = inner.seed
        self.last_dataset: Dataset | None = None
        self.last_trajectories: list[LabelledTrajectory[SceneState, Control]] = []
        self._fits: FitCache = {} if fits is None else fits

    def fit(
        self,
        data: Aggregate[SceneState, Control],
        warm_start: AnyPolicy[SceneState, Control] | None,
    ) -> AnyPolicy[SceneState, Control]:
        key = tuple(id(t) for t in data.trajectories)
        hit = self._fits.get(key)
        if warm_start is None and hit is not None:
            self.last_dataset, self.last_trajectories = hit[2], list(hit[0])
            return hit[1]
        policy = self.inner.fit(data, warm_start)
        self.last_dataset, self.last_trajectories = self.inner.last_dataset, list(data.trajectories)
        if warm_start is None:
            self._fits[key] = (list(data.trajectories), policy, self.last_dataset)
        return policy


class _Recording:
    """Keeps the HC demonstrations so that RC can start from the same first m.

    With a `cache` list (shared between runs of the same supervisor, stream and noise)
    demonstrations already made are handed out again instead of re-simulated.
    """

    def __init__(
        self,
        demonstrator: SupervisorDemonstrator,
        cache: list[LabelledTrajectory[SceneState, Control]] | None = None,
    ) -> None:
        self.demonstrator = demonstrator
        self.demos: list[LabelledTrajectory[SceneState, Control]] = []
        self.cache = [] if cache is None else cache

    def demonstrate(
        self, count: int, rng: np.random.Generator
    ) -> list[LabelledTrajectory[SceneState, Control]]:
        start, end = len(self.demos), len(self.demos) + count
        if end > len(self.cache):
            self.demonstrator.states.next_index = len(self.cache)
            self.cache.extend(self.demonstrator.demonstrate(end - len(self.cache), rng))
        demos = self.cache[start:end]
        self.demos.extend(demos)
        return demos


def run_learning_curves(
    settings: CurveSettings,
    config: WorldConfig | None = None,
    on_event: EventCallback | None = None,
    *,
    fitter_factory: FitterFactory | None = None,
    caches: CurveCaches | None = None,
    on_point: Callable[[CurvePoint], None] | None = None,
) -> list[CurvePoint]:
    """All supervisors' HC and RC curves, in order of completion.

    Torch runs with `settings.threads` threads throughout (training and evaluation).
    `fitter_factory(config, seed, progress, selection)` replaces the preset's CNN fitter
    (the ablation's observation variants); `caches` share demonstrations and fits
    between runs (noiseless demonstrations only: a noisy one depends on its generator);
    `on_point` sees each point as soon as it is measured.
    """
    with torch_threads(settings.threads):
        return _run(
            settings,
            WorldConfig() if config is None else config,
            on_event,
            fitter_factory or cnn_fitter_factory(settings.preset, settings.threads),
            caches,
            on_point,
        )


@dataclass
class CurveCaches:
    """Demonstrations by (supervisor, stream), fits by fitter signature, reference sets."""

    demos: dict[tuple[str, int], list[LabelledTrajectory[SceneState, Control]]] = field(
        default_factory=dict
    )
    fits: dict[str, FitCache] = field(default_factory=dict)
    references: dict[tuple[str, int], ReferenceDemos] = field(default_factory=dict)

    def reference(
        self, kind: str, supervisor: Policy, config: WorldConfig, stream: int
    ) -> ReferenceDemos:
        key = (kind, stream)
        if key not in self.references:
            self.references[key] = ReferenceDemos.make(config, supervisor, stream)
        return self.references[key]


def cnn_fitter_factory(
    preset: PolicyConfig | str, threads: int | None, kind: type[CnnFitter] = CnnFitter
) -> FitterFactory:
    """The CNN fitter of `preset` (a subclass `kind` changes what it sees)."""

    def make(
        config: WorldConfig,
        seed: int,
        progress: ProgressCallback,
        selection: Aggregate[SceneState, Control] | None,
    ) -> CurveFitter:
        return kind(
            config, preset, seed=seed, threads=threads, progress=progress, selection=selection
        )

    return make


def _run(
    settings: CurveSettings,
    config: WorldConfig,
    on_event: EventCallback | None,
    fitter_factory: FitterFactory,
    caches: CurveCaches | None,
    on_point: Callable[[CurvePoint], None] | None,
) -> list[CurvePoint]:
    counts = settings.demo_counts
    per_supervisor = len(settings.arms) * len(counts)
    total = per_supervisor * settings.supervisors
    points: list[CurvePoint] = []
    caches = CurveCaches() if caches is None else caches
    cache_demos = settings.hc_noise.strip() == "none"

    def event(text: str) -> None:
        if on_event is not None:
            on_event(text, len(points), total)

    supervisor = make_supervisor(settings.supervisor, config)
    reference = caches.reference(settings.supervisor, supervisor, config, REFERENCE_STREAM)
    for s in range(settings.supervisors):
        stream_seed = settings.seed * 1000 + s
        noise_seed = np.random.SeedSequence([settings.seed, s])
        hc_rng, rc_rng, loop_rng, hg_rng = (np.random.default_rng(q) for q in noise_seed.spawn(4))
        interventions: list[IterationInterventions] = []
        phase = [""]

        def training(p: TrainingProgress, phase: list[str] = phase) -> None:
            event(f"{phase[0]} training, epoch {p.epoch}/{p.max_epochs}")

        inner = fitter_factory(config, stream_seed, training, None)
        selection = None
        if getattr(inner.preset, "selection", "last") == "best":
            event(f"supervisor {s + 1}: selection demonstrations")
            demos = caches.reference(settings.supervisor, supervisor, config, SELECTION_STREAM)
            selection = Aggregate(list(demos.trajectories))
            inner = fitter_factory(config, stream_seed, training, selection)
        signature = f"{settings.supervisor}/{stream_seed}/{settings.hc_noise}/{inner.signature()}"
        fitter = _SharedFirstFit(inner, caches.fits.setdefault(signature, {}))

        def record(
            checkpoint: Checkpoint[SceneState, Control],
            s: int = s,
            fitter: _SharedFirstFit = fitter,
            interventions: list[IterationInterventions] = interventions,
        ) -> None:
            event(f"supervisor {s + 1}: evaluating {checkpoint.algorithm} @ {checkpoint.n_demos}")
            point = _point(
                s, checkpoint, fitter, supervisor, reference, config, settings.visited_stride
            )
            if checkpoint.algorithm == "hg" and checkpoint.iteration > 0:
                last = interventions[checkpoint.iteration - 1]
                point = replace(
                    point, intervention_rate=last.rate, intervention_mean_steps=last.mean_length
                )
            points.append(point)
            if on_point is not None:
                on_point(points[-1])
            event(f"supervisor {s + 1}: {checkpoint.algorithm} @ {checkpoint.n_demos} done")

        demonstrator = SupervisorDemonstrator(
            config,
            supervisor,
            TrainingStateStream(config, stream_seed),
            make_noise(settings.hc_noise, hc_rng),
        )
        phase[0] = f"supervisor {s + 1}: HC"
        event(f"{phase[0]} demonstrations")
        cache = (
            caches.demos.setdefault((settings.supervisor, stream_seed), []) if cache_demos else None
        )
        recording = _Recording(demonstrator, cache)
        if "hc" in settings.arms:
            learn_hc(recording, fitter, counts, loop_rng, on_checkpoint=record)
        else:
            recording.demonstrate(settings.initial_demos, loop_rng)
        initial = Aggregate(list(recording.demos[: settings.initial_demos]))
        if "rc" in settings.arms:
            phase[0] = f"supervisor {s + 1}: RC"
            event(f"{phase[0]} rollouts and labels")
            learn_dagger(
                demonstrator,
                PolicyRoller(
                    config, TrainingStateStream(config, stream_seed, settings.initial_demos)
                ),
                SupervisorLabeller(supervisor, make_noise(settings.rc_noise, rc_rng)),
                fitter,
                initial_demos=settings.initial_demos,
                iterations=settings.iterations,
                rollouts_per_iteration=settings.rollouts_per_iteration,
                rng=loop_rng,
                beta=settings.beta,
                expert=supervisor if settings.beta > 0 else None,
                retrain=settings.retrain,
                initial=initial,
                on_checkpoint=record,
            )
        if "hg" in settings.arms:
            phase[0] = f"supervisor {s + 1}: HG"
            event(f"{phase[0]} gated rollouts")
            hg_states = TrainingStateStream(config, stream_seed, settings.initial_demos)
            hand = make_noise(settings.hc_noise, hg_rng)
            learn_hg_dagger(
                SyntheticIntervener(config, hg_states, supervisor, settings.intervention, hand),
                fitter, initial, iterations=settings.iterations,
                rollouts_per_iteration=settings.rollouts_per_iteration,
                retrain=settings.retrain, on_checkpoint=record, interventions=interventions,
            )  # fmt: skip
    event("done")
    return points


def _point(
    index: int,
    checkpoint: Checkpoint[SceneState, Control],
    fitter: _SharedFirstFit,
    supervisor: Policy,
    reference: ReferenceDemos,
    config: WorldConfig,
    visited_stride: int,
) -> CurvePoint:
    policy = checkpoint.policy
    act = lockstep(policy)
    rollouts = rollout_batch(act, config, held_out_states(config))
    successes = [r.success_step for r in rollouts if r.success_step is not None]
    table1 = math.nan, math.nan
    if isinstance(policy, StatePolicy) and fitter.last_dataset is not None:
        test = splits(fitter.last_dataset, fitter.preset, fitter.seed).test
        if test is not None:
            loss = surrogate_loss_physical(policy.policy, test, config.bounds)
            table1 = loss.translation_mm, loss.rotation_rad
    common = reference.loss(act, config)
    visited = visited_loss(act, rollouts, supervisor, config, visited_stride)
    trajectories = fitter.last_trajectories
    conflicts = label_conflicts(trajectories, config)
    meta = policy.policy.metadata if isinstance(policy, StatePolicy) else None
    meta = getattr(policy, "metadata", None) if meta is None else meta
    return CurvePoint(
        supervisor=index,
        algorithm=checkpoint.algorithm,
        n_demos=checkpoint.n_demos,
        n_pairs=checkpoint.n_pairs,
        success_rate=len(successes) / len(rollouts),
        n_successes=len(successes),
        n_states=len(rollouts),
        mean_steps_to_success=float(np.mean(successes)) if successes else None,
        translation_mm=table1[0],
        rotation_rad=table1[1],
        reference_translation_mm=common.translation_mm,
        reference_rotation_rad=common.rotation_rad,
        visited_translation_mm=visited.translation_mm,
        visited_rotation_rad=visited.rotation_rad,
        stalled_steps=stalled_steps(rollouts),
        retreat_fraction=retreat_fraction(trajectories),
        near_pairs=conflicts.near_pairs,
        conflict_fraction=conflicts.fraction,
        epochs=meta.epochs if meta is not None else 0,
        train_seconds=meta.train_seconds if meta is not None else math.nan,
    )


def timed(
    settings: CurveSettings, config: WorldConfig | None, on_event: EventCallback | None
) -> tuple[list[CurvePoint], float]:
    started = time.perf_counter()
    points = run_learning_curves(settings, config, on_event)
    return points, time.perf_counter() - started
