"""The paired HC − RC comparison a reviewer asks for: the tests, and the size of the effect.

A p-value says whether a difference is detectable with these participants; it does not say
how large it is or how sure we are of its size. So each paired comparison also carries the
mean difference with two 95 % confidence intervals — Student's t (exact under normality)
and a BCa bootstrap (no normality assumption, which matters for success rates out of 30
trials: bounded, discrete, often tied) — and Cohen's d_z = mean(d) / SD(d), the
standardised effect the power analysis needs, with its exact CI from the non-central t.

The bootstrap is seeded (`BOOTSTRAP_SEED`) so that a report rendered twice shows the same
interval; its resampling error at 10 000 resamples is far below the interval's width.
Degenerate cases (fewer than two pairs, differences all equal) return a point interval or
NaN with a `note`, as the tests in `statistics` do, rather than a library's NaN warning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import special

from lfd_study.analysis.statistics import (
    ArrayLike,
    Summary,
    TTestResult,
    WilcoxonResult,
    paired_differences,
    paired_t_test,
    summarize,
    welch_t_test,
    wilcoxon_signed_rank,
)

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 2017


@dataclass(frozen=True)
class PairedDifference:
    """mean(HC − RC) over pairs, its 95 % CIs (t and BCa bootstrap) and Cohen's d_z."""

    n: int
    mean: float
    sd: float
    t_ci_low: float
    t_ci_high: float
    bootstrap_ci_low: float
    bootstrap_ci_high: float
    d_z: float
    d_z_ci_low: float
    d_z_ci_high: float
    confidence: float = 0.95
    note: str = ""


def t_interval(d: npt.NDArray[np.float64], confidence: float) -> tuple[float, float]:
    """mean ± t_{n−1, (1+c)/2} · SD/√n (the interval `scipy.stats.ttest_rel` reports)."""
    n = d.size
    half = float(special.stdtrit(n - 1, 0.5 + confidence / 2.0)) * float(np.std(d, ddof=1))
    mean = float(np.mean(d))
    return mean - half / math.sqrt(n), mean + half / math.sqrt(n)


def bca_interval(
    d: npt.NDArray[np.float64],
    confidence: float,
    *,
    resamples: int = BOOTSTRAP_RESAMPLES,
    rng: np.random.Generator,
) -> tuple[float, float]:
    """Bias-corrected and accelerated bootstrap CI of the mean (Efron 1987).

    The same construction as `scipy.stats.bootstrap(method="BCa")`: bias from the share of
    resampled means below the observed one, acceleration from the jackknife. Written out
    because the degenerate inputs of a small study make scipy warn and return NaN.
    """
    n = d.size
    theta = float(np.mean(d))
    boot = d[rng.integers(0, n, size=(resamples, n))].mean(axis=1)
    share = (np.count_nonzero(boot < theta) + np.count_nonzero(boot <= theta)) / (2.0 * resamples)
    z0 = float(special.ndtri(share))
    jack = (theta * n - d) / (n - 1)
    spread = jack.mean() - jack
    denominator = 6.0 * float(np.sum(spread**2)) ** 1.5
    accel = float(np.sum(spread**3)) / denominator if denominator > 0 else 0.0
    bounds = []
    for tail in (0.5 - confidence / 2.0, 0.5 + confidence / 2.0):
        z = float(special.ndtri(tail))
        bounds.append(float(special.ndtr(z0 + (z0 + z) / (1.0 - accel * (z0 + z)))))
    low, high = np.percentile(boot, [100.0 * bounds[0], 100.0 * bounds[1]])
    return float(low), float(high)


def d_z_interval(d_z: float, n: int, confidence: float) -> tuple[float, float]:
    """Exact CI of d_z: the non-centrality parameters that put t = d_z·√n at each tail."""
    t = d_z * math.sqrt(n)
    df = n - 1
    low = float(special.nctdtrinc(df, 0.5 + confidence / 2.0, t))
    high = float(special.nctdtrinc(df, 0.5 - confidence / 2.0, t))
    return low / math.sqrt(n), high / math.sqrt(n)


def paired_difference(
    a: ArrayLike,
    b: ArrayLike,
    *,
    confidence: float = 0.95,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> PairedDifference:
    """The size of mean(a − b), with its uncertainty, for paired samples."""
    d = paired_differences(a, b)
    n = int(d.size)
    nan = math.nan
    if n < 2:
        mean = float(d[0]) if n == 1 else nan
        return PairedDifference(
            n, mean, nan, nan, nan, nan, nan, nan, nan, nan, confidence, "fewer than 2 pairs"
        )
    mean = float(np.mean(d))
    sd = float(np.std(d, ddof=1))
    if sd <= 1e-12 * max(1.0, abs(mean)):
        # Every pair differs by the same amount: the interval is that amount, and d_z is
        # undefined (0 when the amount is 0: there is no effect to standardise).
        d_z = 0.0 if mean == 0.0 else math.copysign(math.inf, mean)
        note = "all differences are equal"
        return PairedDifference(
            n, mean, 0.0, mean, mean, mean, mean, d_z, d_z, d_z, confidence, note
        )
    t_low, t_high = t_interval(d, confidence)
    boot_low, boot_high = bca_interval(
        d, confidence, resamples=resamples, rng=np.random.default_rng(seed)
    )
    d_z = mean / sd
    dz_low, dz_high = d_z_interval(d_z, n, confidence)
    return PairedDifference(
        n, mean, sd, t_low, t_high, boot_low, boot_high, d_z, dz_low, dz_high, confidence
    )


@dataclass(frozen=True)
class PairedComparison:
    """HC vs RC on the same participants: summaries, paired t, Wilcoxon, Welch, effect."""

    hc: Summary
    rc: Summary
    paired_t: TTestResult
    wilcoxon: WilcoxonResult
    welch: TTestResult
    difference: PairedDifference


def compare_paired(hc: ArrayLike, rc: ArrayLike) -> PairedComparison:
    """Everything the report says about one paired HC-vs-RC measure (differences HC − RC)."""
    return PairedComparison(
        hc=summarize(hc),
        rc=summarize(rc),
        paired_t=paired_t_test(hc, rc),
        wilcoxon=wilcoxon_signed_rank(hc, rc),
        welch=welch_t_test(hc, rc),
        difference=paired_difference(hc, rc),
    )
