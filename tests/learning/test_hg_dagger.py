"""HG-DAgger: θ_{k+1} sees the initial demos plus only the frames the person drove; the
curve runner draws the HG arm from the same states as RC's and reports take-overs."""

from __future__ import annotations

from typing import Any

import numpy as np

from lfd_study.learning.curves import CurveSettings, run_learning_curves
from lfd_study.learning.hg_dagger import SyntheticIntervener, learn_hg_dagger
from lfd_study.learning.loops import Aggregate
from lfd_study.learning.presets import CnnConfig
from lfd_study.learning.singulation import CnnFitter, SupervisorDemonstrator, TrainingStateStream
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.rollout import Control, StatewisePolicy
from lfd_study.sim.state import SceneState
from lfd_study.supervisors import ScriptedSupervisor
from lfd_study.supervisors.intervention import InterventionParams


class _Backwards(StatewisePolicy):
    """A robot that always retracts: the person must take over."""

    def select_action(self, state: SceneState) -> Control:
        return np.array([0.0, -1.0])


class _Recorder:
    """Records every aggregate it is fitted on and returns the retracting robot."""

    def __init__(self) -> None:
        self.pairs: list[int] = []
        self.trajectories: list[int] = []
        self.labels: list[list[Any]] = []

    def fit(self, data: Aggregate[SceneState, Control], warm_start: Any) -> _Backwards:
        self.pairs.append(data.n_pairs)
        self.trajectories.append(data.n_trajectories)
        self.labels.append([t.controls for t in data.trajectories])
        return _Backwards()


def test_only_human_driven_frames_are_aggregated() -> None:
    config = WorldConfig(horizon=15)
    supervisor = ScriptedSupervisor(config)
    initial = SupervisorDemonstrator(
        config, supervisor, TrainingStateStream(config, 7)
    ).demonstrate(2, np.random.default_rng(0))
    params = InterventionParams(threshold=0.5, delay_steps=2, recover_steps=100)
    intervener = SyntheticIntervener(config, TrainingStateStream(config, 7, 2), supervisor, params)
    fitter = _Recorder()
    interventions: list[Any] = []
    checkpoints = learn_hg_dagger(
        intervener,
        fitter,
        Aggregate(list(initial)),
        iterations=2,
        rollouts_per_iteration=2,
        interventions=interventions,
    )
    assert [c.algorithm for c in checkpoints] == ["hg"] * 3
    assert [c.n_demos for c in checkpoints] == [2, 4, 6]  # a rollout counts as a demo
    assert fitter.trajectories == [2, 4, 6]
    initial_pairs = sum(len(t.labelled_pairs()) for t in initial)
    assert fitter.pairs[0] == initial_pairs
    # each gated rollout: 2 robot steps (the reaction delay), then the person to the end
    for it in interventions:
        for r in it.rollouts:
            assert r.takeovers == (r.steps - 2,)
    added = [sum(r.human_steps for r in it.rollouts) for it in interventions]
    assert fitter.pairs[1] == initial_pairs + added[0]
    assert fitter.pairs[2] == initial_pairs + added[0] + added[1]
    for controls in fitter.labels[2][2:]:  # the robot's own steps carry no label
        assert controls[0] is None
        assert controls[1] is None
        assert all(u is not None for u in controls[2:])


def test_learn_curve_draws_three_arms_paired_on_the_same_states() -> None:
    config = WorldConfig(horizon=12)
    preset = CnnConfig(name="hg-tiny", resolution=32, input_scale=8.0, max_epochs=2)

    def factory(cfg: WorldConfig, seed: int, progress: Any, selection: Any) -> CnnFitter:
        return CnnFitter(cfg, preset, seed=seed, progress=progress, selection=selection)

    settings = CurveSettings(
        supervisors=1,
        initial_demos=2,
        iterations=1,
        rollouts_per_iteration=2,
        hc_noise="none",
        rc_noise="none",
        arms=("hc", "rc", "hg"),
        intervention=InterventionParams(threshold=0.3, delay_steps=1),
    )
    points = run_learning_curves(settings, config, fitter_factory=factory)
    got = {(p.algorithm, p.n_demos): p for p in points}
    assert set(got) == {(a, n) for a in ("hc", "rc", "hg") for n in (2, 4)}
    # the shared first policy: one fit, the same success for all three arms
    assert got["hg", 2].success_rate == got["rc", 2].success_rate == got["hc", 2].success_rate
    assert got["hg", 2].intervention_rate is None
    rate = got["hg", 4].intervention_rate
    assert rate is not None
    assert 0.0 <= rate <= 1.0
    assert got["rc", 4].intervention_rate is None
