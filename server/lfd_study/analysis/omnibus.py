"""Omnibus tests for k ≥ 3 paired conditions (HC, RC and HG on the same participants).

With three conditions the question "does the way of collecting supervision matter at all"
comes before any pair: a repeated-measures ANOVA (participants × conditions, one value per
cell) and, because success rates out of 30 trials are bounded and ten participants are too
few to trust normality or sphericity, Friedman's rank test beside it. The pairs are then
compared with paired t-tests (and Wilcoxon) corrected with Holm's method across the three
pairs (`three_conditions.py`).

Written out, as `statistics.py` is, so that each degenerate case is a decision: at the
first demonstration count every condition's policy is trained on the same shared demos, so
all conditions can be exactly equal. Only the reference distributions come from
`scipy.special`; the tests check both statistics against scipy / statsmodels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import special


@dataclass(frozen=True)
class OmnibusResult:
    """A test statistic with its degrees of freedom and p-value (`df2` NaN for χ²)."""

    n: int
    k: int
    statistic: float
    df1: float
    df2: float
    p_value: float
    note: str = ""


def _matrix(values: npt.ArrayLike) -> npt.NDArray[np.float64]:
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"values must be participants × conditions, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("values must be finite")
    return x


def repeated_measures_anova(values: npt.ArrayLike) -> OmnibusResult:
    """One-way repeated-measures ANOVA on an n × k matrix (rows participants).

    F = MS_conditions / MS_error with (k − 1, (k − 1)(n − 1)) degrees of freedom, no
    sphericity correction (Friedman's test is the check that does not need it). Degenerate
    cases: n < 2 or k < 2 → NaN; no residual variance and no condition effect → F = 0,
    p = 1; no residual variance but an effect → F = inf, p = 0, with a note.
    """
    x = _matrix(values)
    n, k = x.shape
    if n < 2 or k < 2:
        return OmnibusResult(n, k, math.nan, math.nan, math.nan, math.nan, "too few cells")
    grand = float(x.mean())
    ss_conditions = n * float(np.sum((x.mean(axis=0) - grand) ** 2))
    ss_subjects = k * float(np.sum((x.mean(axis=1) - grand) ** 2))
    ss_total = float(np.sum((x - grand) ** 2))
    ss_error = max(0.0, ss_total - ss_conditions - ss_subjects)
    df1, df2 = float(k - 1), float((k - 1) * (n - 1))
    scale = max(1.0, ss_total)
    if ss_error <= 1e-12 * scale:
        if ss_conditions <= 1e-12 * scale:
            return OmnibusResult(n, k, 0.0, df1, df2, 1.0, "all conditions are equal")
        return OmnibusResult(n, k, math.inf, df1, df2, 0.0, "no residual variance")
    f = (ss_conditions / df1) / (ss_error / df2)
    return OmnibusResult(n, k, f, df1, df2, float(special.fdtrc(df1, df2, f)))


def _row_ranks(row: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Ranks 1..k within one participant, ties sharing their average rank."""
    order = np.argsort(row, kind="mergesort")
    ranks = np.empty(row.size, dtype=np.float64)
    i = 0
    while i < row.size:
        j = i
        while j + 1 < row.size and row[order[j + 1]] == row[order[i]]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    return ranks


def friedman(values: npt.ArrayLike) -> OmnibusResult:
    """Friedman's χ² on an n × k matrix, with the correction for tied ranks.

    χ² = [12 / (n k (k + 1)) Σ R_j² − 3 n (k + 1)] / (1 − Σ(t³ − t) / (n k (k² − 1))),
    referred to χ² with k − 1 degrees of freedom (as `scipy.stats.friedmanchisquare`).
    Every participant tied across all conditions → χ² = 0, p = 1, with a note.
    """
    x = _matrix(values)
    n, k = x.shape
    if n < 2 or k < 3:
        return OmnibusResult(n, k, math.nan, math.nan, math.nan, math.nan, "too few cells")
    ranks = np.array([_row_ranks(row) for row in x])
    ties = 0.0
    for row in x:
        _, counts = np.unique(row, return_counts=True)
        ties += float(np.sum(counts.astype(np.float64) ** 3 - counts))
    correction = 1.0 - ties / (n * k * (k * k - 1))
    df = float(k - 1)
    if correction <= 1e-12:
        return OmnibusResult(n, k, 0.0, df, math.nan, 1.0, "every participant tied")
    r = ranks.sum(axis=0)
    chi2 = (12.0 / (n * k * (k + 1)) * float(np.sum(r**2)) - 3.0 * n * (k + 1)) / correction
    return OmnibusResult(n, k, chi2, df, math.nan, float(special.chdtrc(df, chi2)))
