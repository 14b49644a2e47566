"""The report's three-condition section (HC, RC, HG) and its latency section.

Shown when a study has HG policies (curves, omnibus and Holm-corrected tests, take-over
statistics) and whenever human steps carry round trips (latency per participant and
condition, a histogram per condition, the flagged participants and latency against label
quality). Figures and CSVs are written beside the page like the rest of the report.
"""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from lfd_study.analysis import figures
from lfd_study.analysis.inputs import ALL_CONDITIONS, AnalysisInput
from lfd_study.analysis.omnibus import OmnibusResult
from lfd_study.analysis.report_format import fmt, pm, table_html, write_csv
from lfd_study.analysis.statistics import PearsonResult
from lfd_study.analysis.three_conditions import ThreeConditionAnalysis, analyse_three_conditions

CURVES_STEM = "fig_three_conditions"
LATENCY_STEM = "fig_latency_by_condition"


def curves_figure(analysis: ThreeConditionAnalysis) -> Figure:
    """Success against demonstrations, HC, RC and HG, mean ± SE."""
    figure = Figure(figsize=(5.0, 3.6), layout="constrained")
    FigureCanvasAgg(figure)
    ax = figure.add_subplot()
    if not analysis.points:
        ax.set_title("no HG policies", fontsize=9)
        return figure
    x = [p.n_demos for p in analysis.points]
    for shift, condition in zip((-0.6, 0.0, 0.6), ALL_CONDITIONS, strict=True):
        s = [p.summaries[condition] for p in analysis.points]
        ax.errorbar(
            [v + shift for v in x],
            [v.mean for v in s],
            yerr=[np.nan_to_num(v.sem) for v in s],
            color=figures.COLOURS[condition],
            marker="o",
            capsize=3,
            label=condition,
        )
    ax.set_xticks(x)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("demonstrations")
    ax.set_ylabel("success on held-out states")
    ax.legend(frameon=False, loc="lower right")
    return figure


def latency_figure(data: AnalysisInput) -> Figure:
    """A histogram of human-driven steps' round trips per condition, with the flag line."""
    figure = Figure(figsize=(5.0, 3.2), layout="constrained")
    FigureCanvasAgg(figure)
    ax = figure.add_subplot()
    values = {
        c: [s.round_trip_ms for s in data.latency if s.condition == c] for c in ALL_CONDITIONS
    }
    drawn = {c: v for c, v in values.items() if v}
    if not drawn:
        ax.set_title("no round trips recorded", fontsize=9)
        return figure
    top = max(max(v) for v in drawn.values())
    bins = [float(b) for b in np.linspace(0.0, max(top, data.latency_flag_ms) * 1.05, 40)]
    for condition, v in drawn.items():
        ax.hist(
            v,
            bins=bins,
            alpha=0.55,
            color=figures.COLOURS[condition],
            label=f"{condition} ({len(v)})",
        )
    ax.axvline(data.latency_flag_ms, color="0.3", linestyle=":", label="flag threshold (p95)")
    ax.set_xlabel("round trip per human-driven step (ms)")
    ax.set_ylabel("steps")
    ax.legend(frameon=False, fontsize=8, loc="upper right")
    return figure


def _omnibus_text(r: OmnibusResult, chi2: bool) -> str:
    if math.isnan(r.statistic):
        return f"n/a ({html.escape(r.note)})"
    what = f"χ²({r.df1:.0f})" if chi2 else f"F({r.df1:.0f}, {r.df2:.0f})"
    note = f" — {html.escape(r.note)}" if r.note else ""
    return f"{what} = {fmt(r.statistic)}, p = {fmt(r.p_value)}{note}"


def _pearson_text(r: PearsonResult | None) -> str:
    if r is None:
        return "too few values"
    return f"r = {fmt(r.r)} (n = {r.n}), p = {fmt(r.p_value)}"


def three_condition_files(
    data: AnalysisInput, out: Path
) -> tuple[ThreeConditionAnalysis, list[Path], list[Path]]:
    """Compute the section and write its figures and tables (figures, tables)."""
    analysis = analyse_three_conditions(data)
    drawn = figures.save(curves_figure(analysis), out, CURVES_STEM)
    drawn += figures.save(latency_figure(data), out, LATENCY_STEM)
    tables = [
        write_csv(
            out / "three_conditions.csv",
            [
                "n_demos",
                "condition_a",
                "condition_b",
                "n",
                "t",
                "p_t",
                "p_t_holm",
                "p_w",
                "p_w_holm",
                "anova_f",
                "anova_p",
                "friedman_chi2",
                "friedman_p",
            ],
            (
                [
                    p.n_demos,
                    t.a,
                    t.b,
                    t.paired_t.n,
                    t.paired_t.statistic,
                    t.paired_t.p_value,
                    t.holm_p_t,
                    t.wilcoxon.p_value,
                    t.holm_p_wilcoxon,
                    p.anova.statistic,
                    p.anova.p_value,
                    p.friedman.statistic,
                    p.friedman.p_value,
                ]
                for p in analysis.points
                for t in p.pairs
            ),
        ),
        write_csv(
            out / "interventions.csv",
            [
                "iteration",
                "rollouts",
                "rate_mean",
                "rate_sem",
                "length_mean",
                "length_sem",
                "takeovers_per_rollout",
            ],
            (
                [
                    i.iteration,
                    i.rollouts,
                    i.rate.mean,
                    i.rate.sem,
                    i.length.mean,
                    i.length.sem,
                    i.takeovers_per_rollout,
                ]
                for i in analysis.interventions
            ),
        ),
        write_csv(
            out / "latency.csv",
            ["participant", "condition", "n_steps", "median_ms", "p95_ms", "flagged"],
            (
                [s.participant, s.condition, s.n, s.median_ms, s.p95_ms, s.flagged]
                for s in analysis.latency
            ),
        ),
    ]
    return analysis, drawn, tables


def three_condition_html(data: AnalysisInput, analysis: ThreeConditionAnalysis) -> str:
    """The page's sections ('' when the study has neither HG policies nor round trips)."""
    parts: list[str] = []
    if analysis.points:
        parts.append("<h2>Three conditions: HC, RC and HG (interventions)</h2>")
        parts.append(
            '<figure><img src="fig_three_conditions.png" alt="Success rate against the number '
            'of demonstrations for HC, RC and HG, mean ± SE over participants">'
            "<figcaption>Success, mean ± SE over participants</figcaption></figure>"
        )
        rows = []
        for p in analysis.points:
            pairs = "; ".join(
                f"{t.a}–{t.b}: t = {fmt(t.paired_t.statistic)}, Holm p = {fmt(t.holm_p_t)} "
                f"(Wilcoxon Holm p = {fmt(t.holm_p_wilcoxon)})"
                for t in p.pairs
            )
            rows.append(
                [
                    str(p.n_demos),
                    *(pm(p.summaries[c]) for c in ALL_CONDITIONS),
                    str(len(p.complete)),
                    _omnibus_text(p.anova, chi2=False),
                    _omnibus_text(p.friedman, chi2=True),
                    html.escape(pairs),
                ]
            )
        parts.append(
            table_html(
                [
                    "demos",
                    "HC",
                    "RC",
                    "HG",
                    "n (all three)",
                    "RM-ANOVA",
                    "Friedman",
                    "paired t (Holm over the 3 pairs)",
                ],
                rows,
            )
        )
        parts.append(
            "<p>Omnibus tests over the participants measured in all three conditions, then "
            "paired t-tests (Wilcoxon beside) between each pair, Holm-corrected across the "
            "three pairs of a demonstration count.</p>"
        )
        i_rows = [
            [
                str(i.iteration),
                str(i.rollouts),
                pm(i.rate),
                pm(i.length),
                fmt(i.takeovers_per_rollout, 2),
            ]
            for i in analysis.interventions
        ]
        parts.append("<h3>Interventions per iteration</h3>")
        parts.append(
            table_html(
                [
                    "iteration",
                    "rollouts",
                    "take-over rate (share of steps)",
                    "take-over length (steps)",
                    "take-overs per rollout",
                ],
                i_rows,
            )
        )
    if data.latency:
        parts.append("<h2>Latency (round trip per human-driven step)</h2>")
        parts.append(
            '<figure><img src="fig_latency_by_condition.png" alt="Histogram of the round trip '
            'of every human-driven step, one colour per condition, with the flag threshold">'
            "<figcaption>Round trips per condition</figcaption></figure>"
        )
        flagged = ", ".join(analysis.flagged) or "none"
        parts.append(
            f"<p>Flagged (round-trip p95 above {analysis.flag_ms:.0f} ms): "
            f"{html.escape(flagged)}.</p>"
        )
        parts.append(
            table_html(
                ["participant", "condition", "steps", "median (ms)", "p95 (ms)", "flagged"],
                (
                    [
                        html.escape(s.participant),
                        s.condition,
                        str(s.n),
                        f"{s.median_ms:.1f}",
                        f"{s.p95_ms:.1f}",
                        "yes" if s.flagged else "",
                    ]
                    for s in analysis.latency
                ),
            )
        )
        parts.append(
            "<p>Label quality against latency: consistency error |retroactive − teleoperated| "
            f"against the label's delay after its frame, {_pearson_text(analysis.delay_vs_error)}; "
            f"participants' mean error against their round-trip p95, "
            f"{_pearson_text(analysis.p95_vs_error)}.</p>"
        )
    return "\n".join(parts)
