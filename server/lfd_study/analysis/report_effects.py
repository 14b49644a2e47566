"""The report's section on effect sizes, the mixed-effects model and power.

Kept apart from `report` so the core page (the paper's figures and tables) and the
reviewer's questions (how large, how sure, how many participants) can change separately.
"""

from __future__ import annotations

import html
from pathlib import Path

from lfd_study.analysis.compute import AnalysisResult
from lfd_study.analysis.mixed import MixedLogitResult
from lfd_study.analysis.paired import PairedDifference
from lfd_study.analysis.power import PowerAnalysis
from lfd_study.analysis.report_format import Cell, fmt, table_html, write_csv

EFFECTS_TEXT = (
    "Effect sizes: the mean paired difference HC − RC with a 95 % t interval and a 95 % BCa "
    "bootstrap interval (10 000 resamples, fixed seed), and Cohen's d_z = mean/SD of the "
    "differences with its exact non-central-t interval. Secondary analysis: a mixed-effects "
    "logistic model of every held-out trial, logit P(success) = β₀ + β·HC + u_participant + "
    "v_state, fitted with statsmodels' BinomialBayesMixedGLM (variational Bayes; its Laplace "
    "fit did not converge on studies of this size); β is shown with the VB credible interval "
    "and, to quote, the Wald interval of the same model with participant and state as fixed "
    "effects (VB understates β's SD by 25–30 % on simulated studies)."
)


EFFECT_HEADER = [
    "measure",
    "n_pairs",
    "mean_diff_hc_minus_rc",
    "sd_diff",
    "t_ci_low",
    "t_ci_high",
    "bca_ci_low",
    "bca_ci_high",
    "d_z",
    "d_z_ci_low",
    "d_z_ci_high",
    "notes",
]
MIXED_HEADER = [
    "n_demos",
    "n_trials",
    "n_participants",
    "n_states",
    "vb_log_odds_hc_minus_rc",
    "vb_sd",
    "vb_ci_low",
    "vb_ci_high",
    "glm_log_odds_hc_minus_rc",
    "glm_ci_low",
    "glm_ci_high",
    "participant_sd",
    "state_sd",
    "notes",
]
POWER_HEADER = [
    "source",
    "effect",
    "sd_difference",
    "d_z",
    "alpha",
    "power",
    "n_needed",
    "n_current",
    "power_at_current",
    "largest_sd_at_current",
    "trials",
    "binomial_floor_sd",
    "n_needed_at_floor",
]


def _interval(low: float, high: float) -> str:
    return f"[{fmt(low)}, {fmt(high)}]"


def _difference_cells(d: PairedDifference) -> list[str]:
    return [
        str(d.n),
        fmt(d.mean),
        _interval(d.t_ci_low, d.t_ci_high),
        _interval(d.bootstrap_ci_low, d.bootstrap_ci_high),
        f"{fmt(d.d_z)} {_interval(d.d_z_ci_low, d.d_z_ci_high)}",
        d.note,
    ]


def _differences(result: AnalysisResult) -> list[tuple[str, PairedDifference]]:
    rows = [(f"success @ {p.n_demos}", p.paired.difference) for p in result.success]
    loss = result.surrogate_loss
    rows.append(("surrogate loss, translation (mm)", loss.translation_mm.difference))
    rows.append(("surrogate loss, rotation (rad)", loss.rotation_rad.difference))
    return rows


def _mixed_cells(m: MixedLogitResult) -> list[str]:
    return [
        str(m.n_demos),
        str(m.n_trials),
        f"{fmt(m.log_odds_hc_minus_rc)} {_interval(m.ci_low, m.ci_high)}",
        fmt(m.odds_ratio),
        f"{fmt(m.glm_log_odds)} {_interval(m.glm_ci_low, m.glm_ci_high)}",
        fmt(m.participant_sd),
        fmt(m.state_sd),
        m.note,
    ]


def power_text(p: PowerAnalysis) -> str:
    """The power analysis in sentences (the report's paragraph and `lfd-study power`)."""
    needed = "never (no effect)" if p.n_needed is None else str(p.n_needed)
    at_floor = "never" if p.n_needed_at_floor is None else str(p.n_needed_at_floor)
    lines = [
        f"Source: {p.source}. Effect (HC − RC success) {fmt(p.effect)}, SD of the paired "
        f"differences {fmt(p.sd_difference)}, so d_z = {fmt(p.d_z)}; α = {fmt(p.alpha)} "
        f"two-sided.",
        f"Participants needed for {fmt(100 * p.power)} % power: {needed}.",
    ]
    if p.n_current is not None:
        lines.append(
            f"With {p.n_current} participants the power is "
            f"{fmt(p.power_at_current)}; they reach {fmt(100 * p.power)} % only while the SD "
            f"of the differences is ≤ {fmt(p.largest_sd_at_current)}."
        )
    lines.append(
        f"Binomial-noise floor: with {p.trials} evaluation states and success "
        f"{fmt(p.p_hc)} (HC) vs {fmt(p.p_rc)} (RC), identical participants alone differ by "
        f"SD {fmt(p.binomial_floor_sd)}; even at that floor {at_floor} participants are "
        f"needed for this effect."
    )
    return " ".join(lines)


def effects_html(result: AnalysisResult) -> str:
    """The section's HTML (headings, tables, the power paragraph)."""
    parts = ["<h2>Effect sizes, mixed-effects model and power</h2>"]
    parts.append(f'<p class="methods">{html.escape(EFFECTS_TEXT)}</p>')
    parts.append(
        table_html(
            ["measure", "pairs", "HC − RC", "95 % t CI", "95 % BCa CI", "d_z [95 % CI]", "note"],
            ([name, *_difference_cells(d)] for name, d in _differences(result)),
        )
    )
    parts.append(
        table_html(
            [
                "demos",
                "trials",
                "β VB [95 % CrI]",
                "odds ratio",
                "β fixed-effects GLM [95 % CI]",
                "participant SD",
                "state SD",
                "note",
            ],
            (_mixed_cells(m) for m in result.mixed),
        )
    )
    if result.power is None:
        parts.append("<p>Power: no demonstration count with two or more pairs.</p>")
    else:
        parts.append(f"<p><b>Power.</b> {html.escape(power_text(result.power))}</p>")
    return "\n".join(parts)


def effects_tables(result: AnalysisResult, out: Path) -> list[Path]:
    """effect_sizes.csv, mixed_logit.csv and power.csv."""
    effect_rows: list[list[Cell]] = [
        [
            name,
            d.n,
            d.mean,
            d.sd,
            d.t_ci_low,
            d.t_ci_high,
            d.bootstrap_ci_low,
            d.bootstrap_ci_high,
            d.d_z,
            d.d_z_ci_low,
            d.d_z_ci_high,
            d.note,
        ]
        for name, d in _differences(result)
    ]
    mixed_rows: list[list[Cell]] = [
        [
            m.n_demos,
            m.n_trials,
            m.n_participants,
            m.n_states,
            m.log_odds_hc_minus_rc,
            m.sd,
            m.ci_low,
            m.ci_high,
            m.glm_log_odds,
            m.glm_ci_low,
            m.glm_ci_high,
            m.participant_sd,
            m.state_sd,
            m.note,
        ]
        for m in result.mixed
    ]
    p = result.power
    power_rows: list[list[Cell]] = []
    if p is not None:
        power_rows.append(
            [
                p.source,
                p.effect,
                p.sd_difference,
                p.d_z,
                p.alpha,
                p.power,
                p.n_needed,
                p.n_current,
                p.power_at_current,
                p.largest_sd_at_current,
                p.trials,
                p.binomial_floor_sd,
                p.n_needed_at_floor,
            ]
        )
    return [
        write_csv(
            out / "effect_sizes.csv",
            EFFECT_HEADER,
            effect_rows,
        ),
        write_csv(out / "mixed_logit.csv", MIXED_HEADER, mixed_rows),
        write_csv(out / "power.csv", POWER_HEADER, power_rows),
    ]
