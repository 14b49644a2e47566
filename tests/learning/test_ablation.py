"""`lfd-study ablate`: cells are learn-curve runs with one change; the report is written."""

from __future__ import annotations

from pathlib import Path

import pytest

from lfd_study.learning.ablation import (
    AblationSettings,
    read_points,
    run_ablation,
    write_points,
)
from lfd_study.learning.ablation_report import write_report
from lfd_study.learning.curves import CurveSettings, run_learning_curves
from lfd_study.sim.config import WorldConfig

TINY = {"initial_demos": 2, "iterations": 1, "rollouts_per_iteration": 1}


def test_a_cell_is_learn_curve_with_its_change_and_the_report_is_written(tmp_path: Path) -> None:
    config = WorldConfig(horizon=12)
    settings = AblationSettings(cells=("baseline", "committed", "state-mlp"), seeds=1, **TINY)
    seen: list[int] = []
    rows = run_ablation(settings, config, on_rows=lambda r: seen.append(len(r)))
    assert seen == list(range(1, 13)), "rows are handed out after every policy"
    curve = run_learning_curves(
        CurveSettings(
            supervisors=1, hc_noise="none", rc_noise="none", supervisor="committed", **TINY
        ),
        config,
    )
    committed = [r.point for r in rows if r.cell == "committed"]
    assert [(p.algorithm, p.n_demos, p.success_rate, p.n_pairs) for p in committed] == [
        (p.algorithm, p.n_demos, p.success_rate, p.n_pairs) for p in curve
    ]
    mlp = [r.point for r in rows if r.cell == "state-mlp"]
    assert all(p.n_states == 30 for p in mlp)
    summary = write_report(rows, tmp_path, "test")
    write_points(rows, tmp_path / "points.csv")
    assert [s["cell"] for s in summary] == ["baseline", "committed", "state-mlp"]
    assert (tmp_path / "ablation.png").read_bytes()[:4] == b"\x89PNG"
    table = (tmp_path / "ablation.md").read_text()
    assert "| committed | committed supervisor | 1 |" in table
    assert len((tmp_path / "points.csv").read_text().strip().splitlines()) == 1 + 12
    again = read_points(tmp_path / "points.csv")
    # repr: NaN (no Table I split for the MLP) is not equal to itself, its repr is.
    assert [repr((r.cell, r.seed, r.point)) for r in again] == [
        repr((r.cell, r.seed, r.point)) for r in rows
    ]


def test_unknown_cells_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown cells"):
        AblationSettings(cells=("baseline", "nope"))
