"""The study report: one HTML page, its figures next to it, its tables as CSV.

Everything is derived from one `AnalysisResult`, so the page, the CSVs, `summary.json` and
the dashboard's Analysis tab show the same numbers. The page is self-contained (inline CSS,
no scripts, no network) and links its figures as sibling files, so the output folder can
be zipped, mailed or opened from a USB stick. Files are written to a temporary name and
renamed; the HTML is written last, so a page that exists links only finished files.
"""

from __future__ import annotations

import html
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from lfd_study.analysis import figures
from lfd_study.analysis.compute import AnalysisResult, QuestionnaireItem, compute_analysis
from lfd_study.analysis.inputs import AnalysisInput
from lfd_study.analysis.null_run import null_html, null_rows, null_table
from lfd_study.analysis.paired import PairedComparison
from lfd_study.analysis.report_effects import effects_html, effects_tables
from lfd_study.analysis.report_format import (
    Cell,
    figure_html,
    fmt,
    pm,
    table_html,
    write_csv,
    write_text,
)
from lfd_study.analysis.report_three_conditions import three_condition_files, three_condition_html
from lfd_study.analysis.statistics import PearsonResult, Summary

#: Why these tests — printed in the report next to the numbers they qualify.
METHODS_TEXT = (
    "Every participant contributes a policy in both conditions, so HC and RC are compared "
    "within participants: a paired t-test on per-participant values (HC − RC), with the "
    "Wilcoxon signed-rank test (zero differences dropped; exact null distribution when there "
    "are no ties, normal approximation otherwise) as a non-parametric check, because success "
    "rates out of a few held-out trials are bounded and discrete and ten differences are "
    "too few to rely on normality. Welch's t-test is shown for the surrogate loss as the "
    "unpaired reading of the paper's Table I. p-values are two-sided; for success, Holm's "
    "correction across demonstration counts is given too. Where all paired differences are "
    "zero (e.g. at 20 demonstrations, when both conditions' policies share the same "
    "teleoperated data) the tests report p = 1. Correlations are Pearson's r with a "
    "Fisher-z 95 % confidence interval; frames are pooled over participants for the overall "
    "r, as in the paper. Means are over participants; error bars and ± are standard errors."
)


@dataclass(frozen=True)
class ReportFiles:
    """What `write_report` wrote: the page, the figures and the tables (all in one folder)."""

    html: Path
    figures: tuple[Path, ...]
    tables: tuple[Path, ...]
    summary_json: Path

    def all(self) -> tuple[Path, ...]:
        return (self.html, *self.figures, *self.tables, self.summary_json)


def _summary_cells(summary: Summary) -> list[Cell]:
    return [summary.n, summary.mean, summary.sem]


def _test_cells(c: PairedComparison) -> list[Cell]:
    t, w = c.paired_t, c.wilcoxon
    notes = "; ".join(dict.fromkeys(n for n in (t.note, w.note) if n))
    return [
        t.n,
        t.mean_difference,
        t.statistic,
        t.df,
        t.p_value,
        w.statistic,
        w.p_value,
        w.method,
        notes,
    ]


SUMMARY_HEADER = ["hc_n", "hc_mean", "hc_sem", "rc_n", "rc_mean", "rc_sem"]
TEST_HEADER = [
    "n_pairs",
    "mean_diff_hc_minus_rc",
    "paired_t",
    "paired_t_df",
    "paired_t_p",
    "wilcoxon_w",
    "wilcoxon_p",
    "wilcoxon_method",
    "notes",
]


def _tables(data: AnalysisInput, result: AnalysisResult, out: Path) -> list[Path]:
    written = [
        write_csv(
            out / "success_vs_demos.csv",
            ["n_demos", *SUMMARY_HEADER, *TEST_HEADER, "paired_t_p_holm", "wilcoxon_p_holm"],
            (
                [
                    p.n_demos,
                    *_summary_cells(p.hc),
                    *_summary_cells(p.rc),
                    *_test_cells(p.paired),
                    p.holm_p_t,
                    p.holm_p_wilcoxon,
                ]
                for p in result.success
            ),
        ),
        write_csv(
            out / "surrogate_loss.csv",
            ["dof", "unit", *SUMMARY_HEADER, *TEST_HEADER, "welch_t", "welch_df", "welch_p"],
            (
                [
                    dof,
                    unit,
                    *_summary_cells(c.hc),
                    *_summary_cells(c.rc),
                    *_test_cells(c),
                    c.welch.statistic,
                    c.welch.df,
                    c.welch.p_value,
                ]
                for dof, unit, c in (
                    ("translation", "mm", result.surrogate_loss.translation_mm),
                    ("rotation", "rad", result.surrogate_loss.rotation_rad),
                )
            ),
        ),
        write_csv(
            out / "consistency.csv",
            ["scope", "quantity", "n", "r", "ci_low", "ci_high", "p", "notes"],
            (
                [scope, quantity, r.n, r.r, r.ci_low, r.ci_high, r.p_value, r.note]
                for scope, quantity, r in _consistency_rows(result)
            ),
        ),
        write_csv(
            out / "questionnaire.csv",
            ["instrument", "item", "scale_min", "scale_max", *SUMMARY_HEADER, *TEST_HEADER],
            (
                [
                    q.instrument,
                    q.item,
                    q.scale_min,
                    q.scale_max,
                    *_summary_cells(q.comparison.hc),
                    *_summary_cells(q.comparison.rc),
                    *_test_cells(q.comparison),
                ]
                for q in result.questionnaire
            ),
        ),
        write_csv(
            out / "per_participant.csv",
            ["participant", "measure", "condition", "n_demos", "value"],
            _per_participant_rows(data),
        ),
    ]
    return written


def _consistency_rows(result: AnalysisResult) -> list[tuple[str, str, PearsonResult]]:
    c = result.consistency
    rows = [
        ("all", "rotation", c.rotation),
        ("all", "translation", c.translation),
        ("all", "angle", c.angle),
    ]
    for code, rotation, translation, angle in c.per_participant:
        rows += [
            (code, "rotation", rotation),
            (code, "translation", translation),
            (code, "angle", angle),
        ]
    return rows


def _per_participant_rows(data: AnalysisInput) -> list[list[Cell]]:
    rows: list[list[Cell]] = []
    for s in sorted(data.success, key=lambda r: (r.participant, r.condition, r.n_demos)):
        rows.append([s.participant, "success_rate", s.condition, s.n_demos, s.success_rate])
    for loss in sorted(data.surrogate_loss, key=lambda r: (r.participant, r.condition)):
        rows.append(
            [
                loss.participant,
                "surrogate_translation_mm",
                loss.condition,
                loss.n_demos,
                loss.translation_mm,
            ]
        )
        rows.append(
            [
                loss.participant,
                "surrogate_rotation_rad",
                loss.condition,
                loss.n_demos,
                loss.rotation_rad,
            ]
        )
    for a in sorted(data.questionnaire, key=lambda r: (r.participant, r.instrument, r.item)):
        rows.append([a.participant, f"{a.instrument}:{a.item}", a.condition, None, a.value])
    return rows


def _figures(data: AnalysisInput, result: AnalysisResult, out: Path) -> list[Path]:
    drawn: list[tuple[str, Figure]] = [
        ("fig5_success_vs_demos", figures.success_figure(result, data.baselines)),
        ("table1_surrogate_loss", figures.surrogate_loss_figure(result)),
        ("fig7_consistency", figures.consistency_figure(data, result)),
        ("fig1_trajectory_overlay", figures.overlay_figure(data, result)),
    ]
    for instrument, items in _by_instrument(result.questionnaire).items():
        drawn.append(
            (f"questionnaire_{_slug(instrument)}", figures.questionnaire_figure(instrument, items))
        )
    written: list[Path] = []
    for stem, figure in drawn:
        written += figures.save(figure, out, stem)
    return written


def _by_instrument(items: Sequence[QuestionnaireItem]) -> dict[str, list[QuestionnaireItem]]:
    grouped: dict[str, list[QuestionnaireItem]] = {}
    for item in items:
        grouped.setdefault(item.instrument, []).append(item)
    return grouped


def _slug(text: str) -> str:
    """A file-name-safe stem: instrument names come from protocol files, not from us."""
    cleaned = "".join(ch if ch.isalnum() else "_" for ch in text.lower()).strip("_")
    return cleaned or "items"


def _test_text(c: PairedComparison) -> tuple[str, str]:
    t, w = c.paired_t, c.wilcoxon
    t_text = f"t({fmt(t.df)}) = {fmt(t.statistic)}, p = {fmt(t.p_value)}"
    w_text = f"W = {fmt(w.statistic)}, p = {fmt(w.p_value)} ({w.method}, n = {w.n})"
    if t.note:
        t_text += f" [{t.note}]"
    if w.note:
        w_text += f" [{w.note}]"
    return t_text, w_text


CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2rem auto;padding:0 1rem;
color:#222;line-height:1.45}
table{border-collapse:collapse;margin:0.5rem 0 1.5rem;font-size:0.9rem}
th,td{border:1px solid #ccc;padding:0.25rem 0.5rem;text-align:right}
th{background:#f2f2f2}
td:first-child,th:first-child{text-align:left}
figure{margin:1rem 0}
img{max-width:100%;height:auto}
figcaption{font-size:0.85rem;color:#555}
.methods{background:#f7f7f4;border-left:4px solid #1a9c8f;padding:0.5rem 1rem;font-size:0.9rem}
"""


def _baselines_html(baselines: Mapping[str, Any] | None) -> str:
    """The state set's baselines on the same held-out states, or how to compute them."""
    if baselines is None:
        return (
            '<p class="baselines">Baselines (supervisor, best constant, random) not computed '
            "for this study's state set and settings: run <code>lfd-study sim --baselines"
            "</code>.</p>"
        )
    control = baselines.get("best_constant_control")
    return (
        f'<p class="baselines">On the same held-out states of '
        f"{html.escape(str(baselines['state_set_version']))}: scripted supervisor "
        f"{baselines['supervisor']:.2f}, best constant control "
        f"{baselines['best_constant']:.2f} (at {html.escape(str(control))}), random "
        f"{baselines['random']:.2f}.</p>"
    )


def render_html(
    data: AnalysisInput,
    result: AnalysisResult,
    questionnaire_stems: Sequence[str],
    null_section: str = "",
    three_section: str = "",
) -> str:
    """The report page (figures and CSVs referenced as sibling files)."""
    parts: list[str] = []
    arms = "HC vs RC vs HG" if any(r.condition == "HG" for r in data.success) else "HC vs RC"
    title = f"Study {result.study}: {arms} sampling"
    parts.append(f"<h1>{html.escape(title)}</h1>")
    why = result.exclusion_reasons
    excluded = (
        "; ".join(f"{code} ({why.get(code, 'withdrawn')})" for code in result.excluded)
        if result.excluded
        else "none"
    )
    parts.append(
        f"<p>{len(result.participants)} participants analysed "
        f"({html.escape(', '.join(result.participants))}); excluded: "
        f"{html.escape(excluded)}. Tables: "
        '<a href="success_vs_demos.csv">success</a>, '
        '<a href="surrogate_loss.csv">surrogate loss</a>, '
        '<a href="consistency.csv">consistency</a>, '
        '<a href="questionnaire.csv">questionnaires</a>, '
        '<a href="per_participant.csv">per participant</a>, '
        '<a href="effect_sizes.csv">effect sizes</a>, '
        '<a href="mixed_logit.csv">mixed model</a>, '
        '<a href="power.csv">power</a>, '
        '<a href="summary.json">summary.json</a>.</p>'
    )
    parts.append(f'<p class="methods"><b>Statistics.</b> {html.escape(METHODS_TEXT)}</p>')

    parts.append("<h2>Success vs number of demonstrations (Fig. 5)</h2>")
    parts.append(figure_html("fig5_success_vs_demos", "Success rate, mean ± SE over participants"))
    parts.append(_baselines_html(data.baselines))
    rows = []
    for p in result.success:
        t_text, w_text = _test_text(p.paired)
        rows.append(
            [
                str(p.n_demos),
                pm(p.hc),
                pm(p.rc),
                t_text,
                fmt(p.holm_p_t),
                w_text,
                fmt(p.holm_p_wilcoxon),
            ]
        )
    parts.append(
        table_html(
            ["demos", "HC", "RC", "paired t", "Holm p", "Wilcoxon", "Holm p"],
            rows,
        )
    )

    parts.append(effects_html(result))
    if null_section:
        parts.append(null_section)
    if three_section:
        parts.append(three_section)

    parts.append("<h2>Surrogate loss on held-out demonstrations (Table I)</h2>")
    table = result.surrogate_loss
    loss_rows = []
    for name, digits, c in (
        ("Translation (mm)", 2, table.translation_mm),
        ("Rotation (rad)", 2, table.rotation_rad),
    ):
        t_text, w_text = _test_text(c)
        welch = f"t({fmt(c.welch.df)}) = {fmt(c.welch.statistic)}, p = {fmt(c.welch.p_value)}"
        loss_rows.append([name, pm(c.hc, digits), pm(c.rc, digits), t_text, w_text, welch])
    parts.append(table_html(["", "HC LfD", "RC LfD", "paired t", "Wilcoxon", "Welch t"], loss_rows))
    demos = sorted(set(table.n_demos_hc) | set(table.n_demos_rc))
    parts.append(
        f"<p>Each participant's policy with the most demonstrations "
        f"(n_demos: {html.escape(', '.join(map(str, demos)) or 'n/a')}).</p>"
    )
    parts.append(figure_html("table1_surrogate_loss", "Surrogate loss, mean ± SE"))

    parts.append("<h2>Consistency of retroactive and teleoperated control (Fig. 7)</h2>")
    cons = result.consistency
    parts.append(
        f"<p>{cons.n_frames} frames labelled retroactively after teleoperation; "
        f"{cons.n_angle_frames} with a non-zero control in both (used for the angle).</p>"
    )
    parts.append(figure_html("fig7_consistency", "Teleoperated vs retroactive controls"))
    parts.append(
        table_html(
            ["scope", "quantity", "n", "Pearson r", "95 % CI", "p"],
            (
                [
                    scope,
                    quantity,
                    str(r.n),
                    fmt(r.r),
                    f"[{fmt(r.ci_low)}, {fmt(r.ci_high)}]",
                    fmt(r.p_value),
                ]
                for scope, quantity, r in _consistency_rows(result)
            ),
        )
    )

    parts.append("<h2>Trajectories on one initial state (Fig. 1)</h2>")
    o = result.overlay
    parts.append(
        f"<p>Initial state {html.escape(o.initial_state or 'n/a')}: {o.n_hc} HC demonstrations "
        f"and {o.n_rc} RC rollouts"
        + (f" and {o.n_hg} HG rollouts" if o.n_hg else "")
        + " (the state with the most paths of the rarer condition).</p>"
    )
    caption = "Gripper paths, HC, RC and HG" if o.n_hg else "Gripper paths, HC and RC"
    parts.append(figure_html("fig1_trajectory_overlay", caption))

    parts.append("<h2>Questionnaires per condition</h2>")
    for stem in questionnaire_stems:
        parts.append(figure_html(stem, stem.removeprefix("questionnaire_")))
    q_rows = []
    for q in result.questionnaire:
        t_text, w_text = _test_text(q.comparison)
        q_rows.append(
            [
                q.instrument,
                q.item,
                f"{fmt(q.scale_min)}–{fmt(q.scale_max)}",
                pm(q.comparison.hc),
                pm(q.comparison.rc),
                t_text,
                w_text,
            ]
        )
    parts.append(
        table_html(["instrument", "item", "scale", "HC", "RC", "paired t", "Wilcoxon"], q_rows)
    )
    body = "\n".join(parts)
    return (
        '<!doctype html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(title)}</title><style>{CSS}</style></head>"
        f"<body>\n{body}\n</body></html>\n"
    )


def write_report(
    data: AnalysisInput,
    out_dir: Path,
    *,
    result: AnalysisResult | None = None,
    null: tuple[str, AnalysisResult] | None = None,
) -> ReportFiles:
    """Compute (unless given) and write the whole report into `out_dir`.

    `null` (its study's name and result) is a simulated study's null run: the page then
    shows the comparison beside it, and null_comparison.csv is written.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    result = result if result is not None else compute_analysis(data)
    figure_paths = _figures(data, result, out_dir)
    table_paths = _tables(data, result, out_dir) + effects_tables(result, out_dir)
    three_section = ""
    if any(r.condition == "HG" for r in data.success) or data.latency:
        three, drawn, tables = three_condition_files(data, out_dir)
        figure_paths += drawn
        table_paths += tables
        three_section = three_condition_html(data, three)
    null_section = ""
    if null is not None:
        rows = null_rows(result.success, null[1].success)
        table_paths.append(null_table(rows, out_dir))
        null_section = null_html(rows, null[0])
    summary = out_dir / "summary.json"
    write_text(
        summary, json.dumps(result.to_dict(), indent=2, sort_keys=True, allow_nan=False) + "\n"
    )
    stems = sorted({p.stem for p in figure_paths if p.stem.startswith("questionnaire_")})
    page = out_dir / "index.html"
    write_text(page, render_html(data, result, stems, null_section, three_section))
    return ReportFiles(page, tuple(figure_paths), tuple(table_paths), summary)
