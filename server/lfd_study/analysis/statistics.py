"""The study's statistics, computed directly so that each degenerate case is a decision.

Why not call `scipy.stats` and be done: with 10 participants the degenerate cases are
common, not exotic — at 20 demonstrations HC and RC policies are trained on the *same* 20
teleoperated demonstrations, so their paired differences are often exactly zero, and a
library then returns NaN with a warning, or ±inf, depending on the version. Here every such
case returns a result whose `note` says what happened, and the p-value chosen for it is
documented. Only the reference distributions (Student t, normal) come from `scipy.special`
/ `scipy.stats`; the tests check every statistic against `scipy.stats` on generated data.

Choice of tests (the report repeats this):

* Success vs demonstrations — each participant contributes a policy in *both* conditions,
  so the unit of analysis is the participant and the comparison is paired: a paired t-test
  on per-participant success rates (HC − RC) at each demonstration count, with the Wilcoxon
  signed-rank test as a non-parametric check, because success rates out of 30 trials are
  bounded and discrete and 10 differences are too few to trust normality. Holm's
  correction is reported across demonstration counts.
* Surrogate loss — again paired by participant (paired t and Wilcoxon); Welch's t-test is
  reported too because the paper's Table I gives only means ± SE, i.e. an unpaired reading.
* Consistency — Pearson's r with a Fisher-z 95 % confidence interval and the t-test of
  r = 0, overall and per participant, as in the paper.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy import special

ArrayLike = Sequence[float] | npt.NDArray[np.float64]

Alternative = Literal["two-sided"]


def as_sample(values: ArrayLike, name: str) -> npt.NDArray[np.float64]:
    """A one-dimensional finite float sample, or ValueError naming `name`."""
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    return array


def paired_differences(a: ArrayLike, b: ArrayLike) -> npt.NDArray[np.float64]:
    """a − b of two paired samples (same length, each one-dimensional and finite)."""
    x = as_sample(a, "a")
    y = as_sample(b, "b")
    if x.shape != y.shape:
        raise ValueError(f"paired samples differ in length: {x.size} vs {y.size}")
    return x - y


def t_two_sided_p(t: float, df: float) -> float:
    """P(|T| >= |t|) for Student's t with `df` degrees of freedom."""
    # stdtr is the t CDF; the two tails are symmetric.
    return float(2.0 * special.stdtr(df, -abs(t)))


def _normal_two_sided_p(z: float) -> float:
    return float(2.0 * special.ndtr(-abs(z)))


@dataclass(frozen=True)
class Summary:
    """Mean ± standard error of the mean over `n` values (SEM uses the n−1 deviation)."""

    n: int
    mean: float
    sd: float
    sem: float


def summarize(values: ArrayLike) -> Summary:
    """Mean, SD and SEM; NaN where undefined (mean of none, spread of one) rather than 0.

    A spread of one value is reported as NaN, not 0, so an error bar of a single
    participant is not drawn as if it were perfectly certain.
    """
    x = as_sample(values, "values")
    n = int(x.size)
    if n == 0:
        return Summary(0, math.nan, math.nan, math.nan)
    mean = float(np.mean(x))
    if n == 1:
        return Summary(1, mean, math.nan, math.nan)
    sd = float(np.std(x, ddof=1))
    if sd <= 1e-12 * abs(mean):
        # Equal values read back through unit conversions differ in the last bit; report the
        # spread they really have (none) rather than 1e-18.
        sd = 0.0
    return Summary(n, mean, sd, sd / math.sqrt(n))


@dataclass(frozen=True)
class TTestResult:
    """A t statistic with its degrees of freedom and two-sided p-value."""

    n: int
    mean_difference: float
    statistic: float
    df: float
    p_value: float
    note: str = ""


def paired_t_test(a: ArrayLike, b: ArrayLike) -> TTestResult:
    """Paired t-test of mean(a − b) = 0, two-sided.

    Degenerate cases: fewer than 2 pairs → NaN with a note. Differences with zero variance:
    all zero → t = 0, p = 1 (the samples agree exactly, there is no evidence of a
    difference); constant but non-zero → t = ±inf, p = 0 with a note, because that is the
    limit of the test and hiding a perfectly consistent difference would be wrong too.
    """
    d = paired_differences(a, b)
    n = int(d.size)
    if n < 2:
        mean = float(d[0]) if n == 1 else math.nan
        return TTestResult(n, mean, math.nan, math.nan, math.nan, "fewer than 2 pairs")
    mean = float(np.mean(d))
    sd = float(np.std(d, ddof=1))
    df = float(n - 1)
    if sd == 0.0 or sd <= 1e-12 * max(1.0, abs(mean)):
        if mean == 0.0:
            return TTestResult(n, 0.0, 0.0, df, 1.0, "all differences are zero")
        return TTestResult(
            n, mean, math.copysign(math.inf, mean), df, 0.0, "differences have zero variance"
        )
    t = mean / (sd / math.sqrt(n))
    return TTestResult(n, mean, t, df, t_two_sided_p(t, df))


def welch_t_test(a: ArrayLike, b: ArrayLike) -> TTestResult:
    """Welch's unequal-variance t-test of mean(a) = mean(b), two-sided.

    Needs at least 2 values per group. If both groups have zero variance the test is
    undefined: equal means give p = 1, different means t = ±inf, p = 0, with a note.
    """
    x = as_sample(a, "a")
    y = as_sample(b, "b")
    n1, n2 = int(x.size), int(y.size)
    if n1 < 2 or n2 < 2:
        diff = float(np.mean(x) - np.mean(y)) if n1 and n2 else math.nan
        return TTestResult(n1 + n2, diff, math.nan, math.nan, math.nan, "fewer than 2 per group")
    diff = float(np.mean(x) - np.mean(y))
    v1 = float(np.var(x, ddof=1)) / n1
    v2 = float(np.var(y, ddof=1)) / n2
    se2 = v1 + v2
    if se2 == 0.0:
        if diff == 0.0:
            return TTestResult(n1 + n2, 0.0, 0.0, math.nan, 1.0, "both groups constant and equal")
        return TTestResult(
            n1 + n2, diff, math.copysign(math.inf, diff), math.nan, 0.0, "both groups constant"
        )
    t = diff / math.sqrt(se2)
    # Welch–Satterthwaite; a group with zero variance contributes no term.
    denominator = (v1 * v1) / (n1 - 1) + (v2 * v2) / (n2 - 1)
    df = se2 * se2 / denominator
    return TTestResult(n1 + n2, diff, t, df, t_two_sided_p(t, df))


@dataclass(frozen=True)
class WilcoxonResult:
    """Wilcoxon signed-rank test; `statistic` is min(W+, W−) as in scipy's two-sided test.

    `method` is "exact" (the permutation distribution of the signed ranks) or "normal"
    (normal approximation with the tie correction), and `n` counts the non-zero differences
    the test used.
    """

    n: int
    statistic: float
    p_value: float
    method: str
    note: str = ""


def _exact_signed_rank_counts(n: int) -> npt.NDArray[np.float64]:
    """Number of sign assignments of ranks 1..n giving each W+ = 0..n(n+1)/2."""
    top = n * (n + 1) // 2
    counts = np.zeros(top + 1, dtype=np.float64)
    counts[0] = 1.0
    for rank in range(1, n + 1):
        shifted = np.zeros_like(counts)
        shifted[rank:] = counts[: top + 1 - rank]
        counts = counts + shifted
    return counts


def wilcoxon_signed_rank(a: ArrayLike, b: ArrayLike, *, exact_max_n: int = 50) -> WilcoxonResult:
    """Two-sided Wilcoxon signed-rank test of the differences a − b.

    Zero differences are dropped (Wilcoxon's original convention, scipy's default), so a
    participant whose HC and RC policies did equally well carries no signed rank. The exact
    null distribution is used when at most `exact_max_n` differences remain and none are
    tied; otherwise the normal approximation with the tie correction (no continuity
    correction), matching `scipy.stats.wilcoxon`'s defaults. All-zero differences → p = 1
    with a note; no pairs → NaN.
    """
    d = paired_differences(a, b)
    if d.size == 0:
        return WilcoxonResult(0, math.nan, math.nan, "none", "no pairs")
    d = d[d != 0.0]
    n = int(d.size)
    if n == 0:
        return WilcoxonResult(0, 0.0, 1.0, "none", "all differences are zero")
    ranks = _average_ranks(np.abs(d))
    w_plus = float(np.sum(ranks[d > 0]))
    w_minus = float(np.sum(ranks[d < 0]))
    statistic = min(w_plus, w_minus)
    _, tie_counts = np.unique(np.abs(d), return_counts=True)
    has_ties = bool(np.any(tie_counts > 1))
    if n <= exact_max_n and not has_ties:
        counts = _exact_signed_rank_counts(n)
        total = 2.0**n
        # P(W+ <= statistic) doubled; the null is symmetric about n(n+1)/4.
        lower = float(np.sum(counts[: int(statistic) + 1])) / total
        return WilcoxonResult(n, statistic, min(1.0, 2.0 * lower), "exact")
    mean = n * (n + 1) / 4.0
    variance = n * (n + 1) * (2 * n + 1) / 24.0
    variance -= float(np.sum(tie_counts**3 - tie_counts)) / 48.0
    if variance <= 0.0:
        return WilcoxonResult(n, statistic, math.nan, "normal", "zero variance")
    z = (statistic - mean) / math.sqrt(variance)
    note = "ties: normal approximation" if has_ties else ""
    return WilcoxonResult(n, statistic, _normal_two_sided_p(z), "normal", note)


def _average_ranks(values: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Ranks 1..n with ties given their average rank (scipy's `rankdata` default)."""
    order = np.argsort(values, kind="mergesort")
    sorted_values = values[order]
    ranks = np.empty(values.size, dtype=np.float64)
    start = 0
    while start < values.size:
        stop = start + 1
        while stop < values.size and sorted_values[stop] == sorted_values[start]:
            stop += 1
        ranks[order[start:stop]] = (start + 1 + stop) / 2.0
        start = stop
    return ranks


@dataclass(frozen=True)
class PearsonResult:
    """Pearson's r, the two-sided p-value of r = 0, and a Fisher-z confidence interval."""

    n: int
    r: float
    p_value: float
    ci_low: float
    ci_high: float
    confidence: float = 0.95
    note: str = ""


def pearson(x: ArrayLike, y: ArrayLike, *, confidence: float = 0.95) -> PearsonResult:
    """Pearson correlation with p-value (t with n−2 df) and Fisher-z CI.

    Fewer than 3 pairs or a constant variable → NaN with a note (r is undefined, not 0).
    The CI needs n > 3; with n = 3 it is (−1, 1). |r| = 1 gives p = 0 and a degenerate CI.
    """
    a = as_sample(x, "x")
    b = as_sample(y, "y")
    if a.shape != b.shape:
        raise ValueError(f"x and y differ in length: {a.size} vs {b.size}")
    n = int(a.size)
    nan = math.nan
    if n < 3:
        return PearsonResult(n, nan, nan, nan, nan, confidence, "fewer than 3 pairs")
    da = a - np.mean(a)
    db = b - np.mean(b)
    saa = float(np.dot(da, da))
    sbb = float(np.dot(db, db))
    if saa == 0.0 or sbb == 0.0:
        return PearsonResult(n, nan, nan, nan, nan, confidence, "a variable is constant")
    r = float(np.dot(da, db)) / math.sqrt(saa * sbb)
    r = max(-1.0, min(1.0, r))
    df = n - 2
    if abs(r) == 1.0:
        return PearsonResult(n, r, 0.0, r, r, confidence, "perfect correlation")
    t = r * math.sqrt(df / (1.0 - r * r))
    p = t_two_sided_p(t, df)
    if n <= 3:
        return PearsonResult(n, r, p, -1.0, 1.0, confidence, "CI needs more than 3 pairs")
    z = math.atanh(r)
    half_width = float(special.ndtri(0.5 + confidence / 2.0)) / math.sqrt(n - 3)
    return PearsonResult(n, r, p, math.tanh(z - half_width), math.tanh(z + half_width), confidence)


def holm_adjust(p_values: Sequence[float]) -> list[float]:
    """Holm–Bonferroni adjusted p-values; NaN entries stay NaN and do not count as tests.

    Used across the demonstration counts of Fig. 5, where three paired tests are run on the
    same participants.
    """
    indexed = [(p, i) for i, p in enumerate(p_values) if not math.isnan(p)]
    m = len(indexed)
    adjusted = [math.nan] * len(p_values)
    running = 0.0
    for rank, (p, i) in enumerate(sorted(indexed)):
        running = max(running, min(1.0, (m - rank) * p))
        adjusted[i] = running
    return adjusted
