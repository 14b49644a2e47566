"""The torch backend stores Table I's held-out surrogate loss where the analysis reads it,
and the loss on the common reference demonstrations beside it."""

from __future__ import annotations

import math

import numpy as np

from lfd_study.analysis.loader import SURROGATE_METRICS_KEY
from lfd_study.learning.observations import dataset_from_states
from lfd_study.learning.presets import FAST
from lfd_study.learning.training import splits
from lfd_study.sim.initial_states import training_states
from lfd_study.sim.rollout import rollout
from lfd_study.sim.state import SceneState
from lfd_study.study.protocol_settings import Settings
from lfd_study.study.sim_setup import world_config
from lfd_study.study.training.backends import DemoTrajectory, TrainProgress
from lfd_study.study.training.torch_backend import (
    HOLDOUT_SURROGATE_KEY,
    REFERENCE_SURROGATE_KEY,
    TorchBackend,
)
from lfd_study.supervisors import ScriptedSupervisor


def test_training_metrics_carry_the_held_out_surrogate_loss() -> None:
    settings = Settings(horizon=30)
    config = world_config(settings)
    supervisor = ScriptedSupervisor(config)
    demos = []
    for i, state in enumerate(training_states(config, 7, 10)):
        pairs = rollout(supervisor, config, state).pairs()
        demos.append(
            DemoTrajectory(
                trajectory_id=i,
                kind="hc_demo",
                states=[s.to_json() for s, _ in pairs],
                controls=[(float(u[0]), float(u[1])) for _, u in pairs],
            )
        )
    seen: list[TrainProgress] = []

    outcome = TorchBackend(threads=1).train(
        demos, preset="fast", seed=0, settings=settings, progress=seen.append
    )

    assert HOLDOUT_SURROGATE_KEY == SURROGATE_METRICS_KEY
    loss = outcome.metrics[HOLDOUT_SURROGATE_KEY]
    assert loss["n_pairs"] > 0
    # Physical units: errors of normalised controls scaled by ±1 cm (in mm) and ±1.5°.
    assert 0.0 < loss["translation_mm"] < 20.0
    assert 0.0 < loss["rotation_rad"] < 2 * math.radians(1.5)
    assert np.isfinite([loss["translation_mm"], loss["rotation_rad"]]).all()
    # Table I's split: 2 of the 10 demonstrations (10 of 60), never trained on.
    data = dataset_from_states(
        [
            ([SceneState.from_json(s) for s in d.states], [np.asarray(u) for u in d.controls])
            for d in demos
        ],
        config,
        FAST.resolution,
    )
    test = splits(data, FAST, 0).test
    assert test is not None
    assert test.n_trajectories == 2
    assert loss["n_pairs"] == len(test)
    reference = outcome.metrics[REFERENCE_SURROGATE_KEY]
    assert reference["n_pairs"] > 0
    assert 0.0 < reference["translation_mm"] < 20.0
    assert seen
