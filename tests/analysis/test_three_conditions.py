"""Three paired conditions: the omnibus tests against scipy / statsmodels, Holm against
statsmodels, and the report's three-condition and latency sections on generated data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from statsmodels.stats.anova import AnovaRM
from statsmodels.stats.multitest import multipletests

from lfd_study.analysis.inputs import (
    AnalysisInput,
    ConsistencyFrame,
    InterventionRecord,
    LatencySample,
    SuccessRecord,
)
from lfd_study.analysis.omnibus import friedman, repeated_measures_anova
from lfd_study.analysis.report import write_report
from lfd_study.analysis.statistics import holm_adjust
from lfd_study.analysis.three_conditions import analyse_three_conditions


def _matrix(seed: int, n: int, discrete: bool) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.normal([0.7, 0.5, 0.65], 0.15, size=(n, 3)) + rng.normal(0, 0.1, size=(n, 1))
    return np.round(np.clip(x, 0, 1) * 30) / 30 if discrete else x


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize(("n", "discrete"), [(4, False), (10, True), (25, False)])
def test_omnibus_matches_statsmodels_and_scipy(seed: int, n: int, discrete: bool) -> None:
    x = _matrix(seed, n, discrete)
    long = pd.DataFrame(
        [(i, c, x[i, j]) for i in range(n) for j, c in enumerate("abc")],
        columns=["subject", "condition", "y"],
    )
    table = AnovaRM(long, "y", "subject", within=["condition"]).fit().anova_table
    ours = repeated_measures_anova(x)
    assert ours.statistic == pytest.approx(table["F Value"].iloc[0], rel=1e-9)
    assert (ours.df1, ours.df2) == (table["Num DF"].iloc[0], table["Den DF"].iloc[0])
    assert ours.p_value == pytest.approx(table["Pr > F"].iloc[0], rel=1e-7)
    ref = stats.friedmanchisquare(x[:, 0], x[:, 1], x[:, 2])  # ties corrected, as ours
    mine = friedman(x)
    assert mine.statistic == pytest.approx(ref.statistic, rel=1e-9)
    assert mine.p_value == pytest.approx(ref.pvalue, rel=1e-9)


def test_holm_matches_statsmodels_and_degenerate_cases_are_decided() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        p = rng.uniform(0, 0.2, 3)
        _, ref, _, _ = multipletests(p, method="holm")
        assert holm_adjust(list(p)) == pytest.approx(list(ref), rel=1e-12)
    same = np.tile([[0.5, 0.5, 0.5]], (6, 1))  # the shared first policy: all equal
    assert repeated_measures_anova(same).p_value == 1.0
    assert friedman(same).p_value == 1.0
    assert friedman(same).note == "every participant tied"
    shifted = np.array([[0.1, 0.2, 0.3]] * 5) + np.arange(5)[:, None]  # no residual at all
    assert repeated_measures_anova(shifted).p_value == 0.0
    assert np.isnan(repeated_measures_anova([[0.1, 0.2, 0.3]]).statistic)


def _study(n: int = 6) -> AnalysisInput:
    rng = np.random.default_rng(0)
    people = tuple(f"P{i:03d}" for i in range(n))
    success = []
    for p in people:
        for n_demos in (20, 40):
            base = rng.uniform(0.3, 0.6)
            for c, shift in (("HC", 0.2), ("RC", -0.1), ("HG", 0.15)):
                rate = round(min(1.0, max(0.0, base + (shift if n_demos == 40 else 0))) * 30) / 30
                success.append(SuccessRecord(p, c, n_demos, rate, 30))  # type: ignore[arg-type]
    interventions = [
        InterventionRecord(p, k, f"{p}-{k}", 50, 12 - 4 * k, (6 - 2 * k, 6 - 2 * k))
        for p in people
        for k in (0, 1)
    ]
    latency = [
        LatencySample(p, c, float(rt))  # type: ignore[arg-type]
        for i, p in enumerate(people)
        for c in ("HC", "HG")
        for rt in rng.normal(60 + 60 * i, 10, 40).clip(1)
    ]
    frames = [
        ConsistencyFrame(p, "1", t, 0.5, 0.5, 0.5 + 0.001 * d, 0.5, delay_ms=d)
        for p in people[:2]
        for t, d in enumerate(rng.uniform(100, 900, 20))
    ]
    return AnalysisInput(
        "1 three-arm",
        people,
        success=tuple(success),
        interventions=tuple(interventions),
        latency=tuple(latency),
        consistency=tuple(frames),
        latency_flag_ms=250.0,
    )


def test_three_condition_analysis_and_report_section(tmp_path: Path) -> None:
    data = _study()
    analysis = analyse_three_conditions(data)
    assert [p.n_demos for p in analysis.points] == [20, 40]
    final = analysis.points[-1]
    assert len(final.complete) == 6
    assert [(t.a, t.b) for t in final.pairs] == [("HC", "RC"), ("HC", "HG"), ("RC", "HG")]
    assert final.pairs[0].holm_p_t >= final.pairs[0].paired_t.p_value
    assert final.friedman.p_value < 0.05  # RC is lowest for everyone at 40
    assert [i.iteration for i in analysis.interventions] == [0, 1]
    assert analysis.interventions[0].rate.mean == pytest.approx(12 / 50)
    assert analysis.interventions[1].length.mean == pytest.approx(4.0)
    # p95 of N(60 + 60 i, 10): participants 3, 4 and 5 are above 250 ms
    assert analysis.flagged == ("P003", "P004", "P005")
    assert analysis.delay_vs_error is not None
    assert analysis.delay_vs_error.r > 0.99  # the error grows with the delay by construction
    files = write_report(data, tmp_path)
    page = files.html.read_text()
    assert "HC vs RC vs HG" in page
    assert "RM-ANOVA" in page
    assert "Friedman" in page
    assert "Interventions per iteration" in page
    assert "P003, P004, P005" in page
    for name in ("fig_three_conditions.png", "fig_latency_by_condition.png", "latency.csv"):
        assert (tmp_path / name).is_file()
    rows = (tmp_path / "three_conditions.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 3


def test_the_dashboard_lists_the_three_condition_figures() -> None:
    from lfd_study.analysis.compute import compute_analysis
    from lfd_study.api.admin.analysis import _Computed, figure_names

    data = _study()
    names = figure_names(_Computed(data, compute_analysis(data)))
    assert names[-2:] == ["fig_three_conditions", "fig_latency_by_condition"]
    two_arm = AnalysisInput("2 two-arm", data.participants, success=tuple(
        r for r in data.success if r.condition != "HG"
    ))  # fmt: skip
    assert "fig_three_conditions" not in figure_names(_Computed(two_arm, compute_analysis(two_arm)))
