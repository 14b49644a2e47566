"""The curve runner: selection sets apart from every aggregate; points carry diagnostics."""

from __future__ import annotations

import math
from typing import Any

from lfd_study.learning.curves import CurveSettings, run_learning_curves
from lfd_study.learning.presets import CnnConfig
from lfd_study.learning.reference import REFERENCE_STREAM, ReferenceDemos
from lfd_study.learning.singulation import CnnFitter
from lfd_study.sim.config import WorldConfig
from lfd_study.supervisors import ScriptedSupervisor


def test_selection_data_never_come_from_the_policys_own_aggregate() -> None:
    config = WorldConfig(horizon=12)
    preset = CnnConfig(
        name="select-tiny", resolution=32, input_scale=8.0, max_epochs=3, selection="best"
    )
    selected: list[Any] = []
    trained: list[Any] = []

    class Spy(CnnFitter):
        def fit(self, data: Any, warm_start: Any) -> Any:
            trained.extend(s for t in data.trajectories for s in t.states)
            return super().fit(data, warm_start)

    def factory(cfg: WorldConfig, seed: int, progress: Any, selection: Any) -> Spy:
        if selection is not None:
            selected.extend(s for t in selection.trajectories for s in t.states)
        return Spy(cfg, preset, seed=seed, progress=progress, selection=selection)

    settings = CurveSettings(
        supervisors=1,
        initial_demos=2,
        iterations=1,
        rollouts_per_iteration=2,
        hc_noise="none",
        rc_noise="none",
    )
    points = run_learning_curves(settings, config, fitter_factory=factory)
    assert selected
    assert trained
    own = {s.to_json() for s in trained}
    assert not own & {s.to_json() for s in selected}
    reference = ReferenceDemos.make(config, ScriptedSupervisor(config), REFERENCE_STREAM)
    test_states = {s.to_json() for t in reference.trajectories for s in t.states}
    assert not test_states & {s.to_json() for s in selected}, "selection is not the test set"
    assert not test_states & own
    assert {(p.algorithm, p.n_demos) for p in points} == {
        ("hc", 2),
        ("hc", 4),
        ("rc", 2),
        ("rc", 4),
    }
    for p in points:
        assert p.n_states == 30
        assert not math.isnan(p.reference_translation_mm)
        assert not math.isnan(p.visited_translation_mm)
        assert 0.0 <= p.retreat_fraction <= 1.0
        assert p.stalled_steps >= 0
