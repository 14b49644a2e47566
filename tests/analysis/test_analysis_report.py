"""The report written from a generated study: every file is there, and its numbers are
the ones scipy computes from the generated data."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from lfd_study.analysis.compute import compute_analysis
from lfd_study.analysis.inputs import AnalysisInput, SuccessRecord
from lfd_study.analysis.report import write_report
from lfd_study.analysis.synthetic import NASA_TLX_ITEMS, SyntheticStudy, generate

FIGURES = (
    "fig5_success_vs_demos",
    "table1_surrogate_loss",
    "fig7_consistency",
    "fig1_trajectory_overlay",
    "questionnaire_nasa_tlx",
    "questionnaire_likert",
)
TABLES = (
    "success_vs_demos.csv",
    "surrogate_loss.csv",
    "consistency.csv",
    "questionnaire.csv",
    "per_participant.csv",
    "effect_sizes.csv",
    "mixed_logit.csv",
    "power.csv",
)


@pytest.fixture(scope="module")
def study() -> AnalysisInput:
    return generate(SyntheticStudy(), np.random.default_rng(7))


@pytest.fixture(scope="module")
def report_dir(study: AnalysisInput, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report")
    write_report(study, out)
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def test_every_figure_and_table_is_written(report_dir: Path) -> None:
    html = (report_dir / "index.html").read_text()
    for stem in FIGURES:
        for ext in ("png", "svg"):
            path = report_dir / f"{stem}.{ext}"
            assert path.stat().st_size > 1000, path
            assert f'"{stem}.{ext}"' in html
    for name in (*TABLES, "summary.json"):
        assert (report_dir / name).stat().st_size > 0
        assert f'"{name}"' in html
    assert (report_dir / "fig5_success_vs_demos.png").read_bytes()[:4] == b"\x89PNG"
    assert not list(report_dir.glob(".*.tmp")), "temporary files left behind"


def test_success_table_matches_scipy(study: AnalysisInput, report_dir: Path) -> None:
    rows = {int(r["n_demos"]): r for r in _rows(report_dir / "success_vs_demos.csv")}
    assert sorted(rows) == [20, 40, 60]
    for n_demos, row in rows.items():
        hc = {
            s.participant: s.success_rate
            for s in study.success
            if s.n_demos == n_demos and s.condition == "HC"
        }
        rc = {
            s.participant: s.success_rate
            for s in study.success
            if s.n_demos == n_demos and s.condition == "RC"
        }
        codes = sorted(hc)
        a = np.array([hc[c] for c in codes])
        b = np.array([rc[c] for c in codes])
        assert float(row["hc_mean"]) == pytest.approx(a.mean())
        assert float(row["rc_sem"]) == pytest.approx(stats.sem(b))
        assert int(row["n_pairs"]) == len(codes)
        if np.all(a == b):
            # The shared first 20 demonstrations: identical conditions, no evidence of a gap.
            assert float(row["paired_t_p"]) == 1.0
            assert float(row["wilcoxon_p"]) == 1.0
        else:
            assert float(row["paired_t_p"]) == pytest.approx(stats.ttest_rel(a, b).pvalue)
            nonzero = np.abs(a - b)[a != b]
            tied = np.unique(nonzero).size < nonzero.size
            ref_w = stats.wilcoxon(a, b, method="approx" if tied else "exact")
            assert float(row["wilcoxon_p"]) == pytest.approx(ref_w.pvalue)
    assert float(rows[20]["paired_t_p"]) == 1.0


def test_surrogate_loss_table_is_in_physical_units(study: AnalysisInput, report_dir: Path) -> None:
    rows = {r["dof"]: r for r in _rows(report_dir / "surrogate_loss.csv")}
    assert rows["translation"]["unit"] == "mm"
    assert rows["rotation"]["unit"] == "rad"
    for dof, attr in (("translation", "translation_mm"), ("rotation", "rotation_rad")):
        hc = sorted(
            (r.participant, getattr(r, attr)) for r in study.surrogate_loss if r.condition == "HC"
        )
        rc = sorted(
            (r.participant, getattr(r, attr)) for r in study.surrogate_loss if r.condition == "RC"
        )
        a = np.array([v for _, v in hc])
        b = np.array([v for _, v in rc])
        assert float(rows[dof]["hc_mean"]) == pytest.approx(a.mean())
        assert float(rows[dof]["rc_sem"]) == pytest.approx(stats.sem(b))
        assert float(rows[dof]["paired_t_p"]) == pytest.approx(stats.ttest_rel(a, b).pvalue)
        welch = stats.ttest_ind(a, b, equal_var=False)
        assert float(rows[dof]["welch_p"]) == pytest.approx(welch.pvalue)
    # The generator draws normalised errors around 0.21 (ext) and 0.34 (rot): ×10 mm, ×1.5°.
    assert 1.0 < float(rows["translation"]["hc_mean"]) < 3.5
    assert 0.004 < float(rows["rotation"]["hc_mean"]) < 0.015


def test_consistency_correlations_match_scipy(study: AnalysisInput, report_dir: Path) -> None:
    rows = {(r["scope"], r["quantity"]): r for r in _rows(report_dir / "consistency.csv")}
    frames = study.consistency
    tr = np.array([f.teleop_rotation for f in frames])
    rr = np.array([f.retro_rotation for f in frames])
    te = np.array([f.teleop_extension for f in frames])
    re_ = np.array([f.retro_extension for f in frames])
    assert float(rows[("all", "rotation")]["r"]) == pytest.approx(stats.pearsonr(tr, rr)[0])
    assert float(rows[("all", "translation")]["r"]) == pytest.approx(stats.pearsonr(te, re_)[0])
    codes = sorted({f.participant for f in frames})
    assert len(codes) == 5
    for code in codes:
        mine = [f for f in frames if f.participant == code]
        ref = stats.pearsonr([f.teleop_rotation for f in mine], [f.retro_rotation for f in mine])
        row = rows[(code, "rotation")]
        assert float(row["r"]) == pytest.approx(ref.statistic)
        assert float(row["ci_low"]) == pytest.approx(ref.confidence_interval().low)
        assert int(row["n"]) == len(mine)


def test_questionnaire_summary_and_raw_tlx(study: AnalysisInput, report_dir: Path) -> None:
    rows = {(r["instrument"], r["item"]): r for r in _rows(report_dir / "questionnaire.csv")}
    assert {("nasa_tlx", i) for i in NASA_TLX_ITEMS} <= set(rows)
    for condition, column in (("HC", "hc_mean"), ("RC", "rc_mean")):
        per_person = [
            np.mean(
                [
                    a.value
                    for a in study.questionnaire
                    if a.participant == p
                    and a.condition == condition
                    and a.instrument == "nasa_tlx"
                ]
            )
            for p in study.participants
        ]
        assert float(rows[("nasa_tlx", "raw_tlx")][column]) == pytest.approx(np.mean(per_person))
    likert = rows[("likert", "felt_in_control")]
    assert (float(likert["scale_min"]), float(likert["scale_max"])) == (1.0, 7.0)


def test_summary_json_has_the_same_numbers_and_no_nan(report_dir: Path) -> None:
    summary = json.loads((report_dir / "summary.json").read_text())
    rows = _rows(report_dir / "success_vs_demos.csv")
    assert [p["n_demos"] for p in summary["success"]] == [int(r["n_demos"]) for r in rows]
    assert summary["success"][-1]["hc"]["mean"] == pytest.approx(float(rows[-1]["hc_mean"]))
    assert summary["excluded"] == ["W01"]
    assert "NaN" not in (report_dir / "summary.json").read_text()


def test_report_names_excluded_participants_and_the_tests(report_dir: Path) -> None:
    html = (report_dir / "index.html").read_text()
    assert "W01" in html
    assert "paired t-test" in html
    assert "Wilcoxon" in html
    assert "nan" not in html.lower().replace("nasa", "")


def test_svg_output_is_reproducible(study: AnalysisInput, tmp_path: Path) -> None:
    small = AnalysisInput(study="s", participants=study.participants, success=study.success)
    write_report(small, tmp_path / "a")
    write_report(small, tmp_path / "b")
    first = (tmp_path / "a" / "fig5_success_vs_demos.svg").read_bytes()
    assert first == (tmp_path / "b" / "fig5_success_vs_demos.svg").read_bytes()


def test_empty_study_still_gives_every_core_file(tmp_path: Path) -> None:
    files = write_report(AnalysisInput(study="empty", participants=()), tmp_path)
    names = {p.name for p in files.all()}
    for stem in FIGURES[:4]:
        assert f"{stem}.svg" in names
    assert set(TABLES) <= names
    result = compute_analysis(AnalysisInput(study="empty", participants=()))
    assert result.success == ()
    assert math.isnan(result.consistency.rotation.r)


def test_text_cells_are_guarded_against_formula_injection(tmp_path: Path) -> None:
    code = "=HYPERLINK(1)"
    data = AnalysisInput(
        study="x",
        participants=(code,),
        success=(SuccessRecord(code, "HC", 20, 0.5, 30),),
    )
    write_report(data, tmp_path)
    rows = _rows(tmp_path / "per_participant.csv")
    assert rows[0]["participant"] == "'" + code
    assert rows[0]["value"] == "0.5"


def test_effect_sizes_and_power_in_the_report_match_scipy(
    study: AnalysisInput, report_dir: Path
) -> None:
    """The effect-size table's t interval and d_z at 60 demos are scipy's; power.csv's
    participants needed follows from that d_z; the page states the power paragraph."""
    from statsmodels.stats.power import TTestPower

    rows = {r["measure"]: r for r in _rows(report_dir / "effect_sizes.csv")}
    by = {(s.participant, s.condition): s.success_rate for s in study.success if s.n_demos == 60}
    codes = sorted({p for p, _ in by})
    a = np.array([by[(c, "HC")] for c in codes])
    b = np.array([by[(c, "RC")] for c in codes])
    ref = stats.ttest_rel(a, b)
    row = rows["success @ 60"]
    assert float(row["t_ci_low"]) == pytest.approx(ref.confidence_interval().low)
    assert float(row["t_ci_high"]) == pytest.approx(ref.confidence_interval().high)
    d_z = float(ref.statistic) / math.sqrt(len(codes))
    assert float(row["d_z"]) == pytest.approx(d_z)
    assert float(row["bca_ci_low"]) < (a - b).mean() < float(row["bca_ci_high"])
    assert rows["success @ 20"]["notes"] == "all differences are equal"
    (power_row,) = _rows(report_dir / "power.csv")
    expected = math.ceil(TTestPower().solve_power(d_z, alpha=0.05, power=0.8))
    assert int(power_row["n_needed"]) == expected
    mixed = {int(r["n_demos"]): r for r in _rows(report_dir / "mixed_logit.csv")}
    assert mixed[20]["notes"] == "HC and RC trials are identical"
    assert float(mixed[60]["glm_ci_low"]) < float(mixed[60]["glm_log_odds_hc_minus_rc"])
    html = (report_dir / "index.html").read_text()
    assert "Participants needed for 80 % power" in html
    assert "Binomial-noise floor" in html


def test_report_shows_a_null_run_beside_the_comparison(
    study: AnalysisInput, tmp_path: Path
) -> None:
    """With a null study (here: HC and RC equally good), the page has the section and
    null_comparison.csv the study's gap, the null's gap and their difference."""
    null = generate(
        SyntheticStudy(hc_final_success=0.5, rc_final_success=0.5), np.random.default_rng(8)
    )
    files = write_report(study, tmp_path, null=("null", compute_analysis(null)))
    assert tmp_path / "null_comparison.csv" in files.tables
    rows = {int(r["n_demos"]): r for r in _rows(tmp_path / "null_comparison.csv")}
    ours = compute_analysis(study).success[-1].paired.difference.mean
    theirs = compute_analysis(null).success[-1].paired.difference.mean
    assert float(rows[60]["diff"]) == pytest.approx(ours)
    assert float(rows[60]["null_diff"]) == pytest.approx(theirs)
    assert float(rows[60]["diff_minus_null_diff"]) == pytest.approx(ours - theirs)
    assert "beside its null run" in (tmp_path / "index.html").read_text()
