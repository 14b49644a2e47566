"""Three conditions on the same participants: HC, RC and HG (human-gated interventions).

At each demonstration count: each condition's success mean ± SE over everyone measured;
over the participants measured in all three, the omnibus tests (repeated-measures ANOVA
and Friedman, `omnibus.py`), then the three paired comparisons (paired t and Wilcoxon),
Holm-corrected across the three pairs of that count — the pairs are only read once the
omnibus question has been asked, and Holm keeps the family-wise error at α without
assuming the pairs independent. Beside the curves: how often and how long HG
participants took over per iteration, the round trip of every human-driven step per
participant and condition (flagging a p95 above the protocol's threshold), and whether
label quality (retroactive vs teleoperated disagreement in the consistency frames)
follows the delay at which labels were given.
"""

from __future__ import annotations

import itertools
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lfd_study.analysis.inputs import ALL_CONDITIONS, AnalysisInput, Condition, ConsistencyFrame
from lfd_study.analysis.omnibus import OmnibusResult, friedman, repeated_measures_anova
from lfd_study.analysis.statistics import (
    PearsonResult,
    Summary,
    TTestResult,
    WilcoxonResult,
    holm_adjust,
    paired_t_test,
    pearson,
    summarize,
    wilcoxon_signed_rank,
)

PAIRS: tuple[tuple[Condition, Condition], ...] = tuple(itertools.combinations(ALL_CONDITIONS, 2))


@dataclass(frozen=True)
class PairTest:
    a: Condition
    b: Condition
    paired_t: TTestResult
    wilcoxon: WilcoxonResult
    holm_p_t: float
    holm_p_wilcoxon: float


@dataclass(frozen=True)
class ThreeConditionPoint:
    """One demonstration count: summaries, omnibus tests and the Holm-corrected pairs."""

    n_demos: int
    summaries: dict[Condition, Summary]
    #: Participants measured in all three conditions (the tests' n).
    complete: tuple[str, ...]
    anova: OmnibusResult
    friedman: OmnibusResult
    pairs: tuple[PairTest, ...]


@dataclass(frozen=True)
class IterationInterventions:
    """HG iteration k over participants: rate = human-driven share of all steps."""

    iteration: int
    rollouts: int
    rate: Summary
    #: Take-over lengths (steps) pooled over participants' rollouts.
    length: Summary
    takeovers_per_rollout: float


@dataclass(frozen=True)
class LatencySummary:
    """Round trips of one participant's human-driven steps in one condition (ms)."""

    participant: str
    condition: Condition
    n: int
    median_ms: float
    p95_ms: float
    flagged: bool


@dataclass(frozen=True)
class ThreeConditionAnalysis:
    points: tuple[ThreeConditionPoint, ...]
    interventions: tuple[IterationInterventions, ...]
    latency: tuple[LatencySummary, ...]
    flagged: tuple[str, ...]
    flag_ms: float
    #: Label error (|retro − teleop|, normalised, both axes) vs the label's delay, per frame.
    delay_vs_error: PearsonResult | None
    #: Participants' round-trip p95 vs their mean label error.
    p95_vs_error: PearsonResult | None


def _point(n_demos: int, values: dict[tuple[str, Condition], float]) -> ThreeConditionPoint:
    summaries = {
        c: summarize([v for (_, cond), v in sorted(values.items()) if cond == c])
        for c in ALL_CONDITIONS
    }
    people = sorted({p for p, _ in values})
    complete = tuple(p for p in people if all((p, c) in values for c in ALL_CONDITIONS))
    matrix = np.array([[values[(p, c)] for c in ALL_CONDITIONS] for p in complete])
    matrix = matrix.reshape(len(complete), len(ALL_CONDITIONS))
    tests = [
        (
            a,
            b,
            paired_t_test(matrix[:, i], matrix[:, j]),
            wilcoxon_signed_rank(matrix[:, i], matrix[:, j]),
        )
        for (a, b), (i, j) in zip(
            PAIRS, itertools.combinations(range(len(ALL_CONDITIONS)), 2), strict=True
        )
    ]
    holm_t = holm_adjust([t.p_value for _, _, t, _ in tests])
    holm_w = holm_adjust([w.p_value for _, _, _, w in tests])
    pairs = tuple(
        PairTest(a, b, t, w, ht, hw)
        for (a, b, t, w), ht, hw in zip(tests, holm_t, holm_w, strict=True)
    )
    return ThreeConditionPoint(
        n_demos, summaries, complete, repeated_measures_anova(matrix), friedman(matrix), pairs
    )


def three_condition_points(data: AnalysisInput) -> tuple[ThreeConditionPoint, ...]:
    """The curves and tests at every demonstration count any HG policy was evaluated at."""
    by_count: dict[int, dict[tuple[str, Condition], float]] = defaultdict(dict)
    for record in data.success:
        by_count[record.n_demos][(record.participant, record.condition)] = record.success_rate
    hg_counts = sorted({r.n_demos for r in data.success if r.condition == "HG"})
    return tuple(_point(n, by_count[n]) for n in hg_counts)


def intervention_summary(data: AnalysisInput) -> tuple[IterationInterventions, ...]:
    """Per iteration: each participant's take-over rate, and the take-overs' lengths."""
    by_iteration: dict[int, dict[str, list[tuple[int, int, tuple[int, ...]]]]] = defaultdict(
        lambda: defaultdict(list)
    )
    for r in data.interventions:
        by_iteration[r.iteration][r.participant].append((r.steps, r.human_steps, r.takeovers))
    out = []
    for k in sorted(by_iteration):
        people = by_iteration[k]
        rates = [
            sum(h for _, h, _ in rows) / sum(s for s, _, _ in rows)
            for rows in people.values()
            if sum(s for s, _, _ in rows) > 0
        ]
        lengths = [float(n) for rows in people.values() for _, _, runs in rows for n in runs]
        rollouts = sum(len(rows) for rows in people.values())
        out.append(
            IterationInterventions(
                k,
                rollouts,
                summarize(rates),
                summarize(lengths),
                len(lengths) / rollouts if rollouts else math.nan,
            )
        )
    return tuple(out)


def latency_summary(data: AnalysisInput) -> tuple[LatencySummary, ...]:
    groups: dict[tuple[str, Condition], list[float]] = defaultdict(list)
    for sample in data.latency:
        groups[(sample.participant, sample.condition)].append(sample.round_trip_ms)
    out = []
    for (participant, condition), values in sorted(groups.items()):
        x = np.asarray(values, dtype=np.float64)
        p95 = float(np.percentile(x, 95))
        out.append(
            LatencySummary(
                participant,
                condition,
                int(x.size),
                float(np.median(x)),
                p95,
                p95 > data.latency_flag_ms,
            )
        )
    return tuple(out)


def _participant_p95(data: AnalysisInput) -> dict[str, float]:
    groups: dict[str, list[float]] = defaultdict(list)
    for sample in data.latency:
        groups[sample.participant].append(sample.round_trip_ms)
    return {p: float(np.percentile(v, 95)) for p, v in groups.items()}


def _label_error(f: ConsistencyFrame) -> float:
    return math.hypot(f.retro_rotation - f.teleop_rotation, f.retro_extension - f.teleop_extension)


def _correlation(x: Sequence[float], y: Sequence[float]) -> PearsonResult | None:
    return pearson(x, y) if len(x) >= 3 else None


def analyse_three_conditions(data: AnalysisInput) -> ThreeConditionAnalysis:
    """Everything the report's three-condition section shows."""
    latency = latency_summary(data)
    p95 = _participant_p95(data)
    flagged = tuple(sorted(p for p, v in p95.items() if v > data.latency_flag_ms))
    timed = [f for f in data.consistency if f.delay_ms is not None]
    delay_vs_error = _correlation(
        [float(f.delay_ms) for f in timed if f.delay_ms is not None],
        [_label_error(f) for f in timed],
    )
    errors: dict[str, list[float]] = defaultdict(list)
    for f in data.consistency:
        errors[f.participant].append(_label_error(f))
    both = sorted(p for p in p95 if errors.get(p))
    p95_vs_error = _correlation([p95[p] for p in both], [float(np.mean(errors[p])) for p in both])
    return ThreeConditionAnalysis(
        three_condition_points(data),
        intervention_summary(data),
        latency,
        flagged,
        data.latency_flag_ms,
        delay_vs_error,
        p95_vs_error,
    )
