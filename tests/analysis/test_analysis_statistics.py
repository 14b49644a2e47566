"""The analysis statistics agree with scipy.stats on generated data, and say what they do
in the degenerate cases a 10-participant study actually produces."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from lfd_study.analysis import statistics as st

SEEDS = range(12)


def _pairs(seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.normal(0.6, 0.15, n)
    b = a - rng.normal(0.1, 0.2, n)
    return a, b


@pytest.mark.parametrize("seed", SEEDS)
def test_summary_matches_scipy_sem(seed: int) -> None:
    x = np.random.default_rng(seed).normal(size=3 + seed)
    s = st.summarize(x)
    assert s.n == x.size
    assert s.mean == pytest.approx(np.mean(x))
    assert s.sem == pytest.approx(stats.sem(x))


def test_summary_of_none_and_one_is_nan_not_zero() -> None:
    assert math.isnan(st.summarize([]).mean)
    one = st.summarize([0.4])
    assert one.mean == 0.4
    assert math.isnan(one.sem)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n", [2, 5, 10, 40])
def test_paired_t_matches_scipy(seed: int, n: int) -> None:
    a, b = _pairs(seed, n)
    ours = st.paired_t_test(a, b)
    ref = stats.ttest_rel(a, b)
    assert ours.statistic == pytest.approx(ref.statistic, rel=1e-9)
    assert ours.p_value == pytest.approx(ref.pvalue, rel=1e-9, abs=1e-15)
    assert ours.df == n - 1


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize(("n1", "n2"), [(2, 2), (10, 10), (7, 15)])
def test_welch_matches_scipy(seed: int, n1: int, n2: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(2.1, 0.6, n1)
    b = rng.normal(3.4, 3.0, n2)
    ours = st.welch_t_test(a, b)
    ref = stats.ttest_ind(a, b, equal_var=False)
    assert ours.statistic == pytest.approx(ref.statistic, rel=1e-9)
    assert ours.p_value == pytest.approx(ref.pvalue, rel=1e-9, abs=1e-15)
    assert ours.df == pytest.approx(ref.df, rel=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n", [3, 10, 30, 60])
def test_wilcoxon_without_ties_matches_scipy(seed: int, n: int) -> None:
    a, b = _pairs(seed, n)
    ours = st.wilcoxon_signed_rank(a, b)
    ref = stats.wilcoxon(a, b)
    assert ours.method == ("exact" if n <= 50 else "normal")
    assert ours.statistic == pytest.approx(ref.statistic)
    assert ours.p_value == pytest.approx(ref.pvalue, rel=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_wilcoxon_with_ties_and_zeros_matches_scipy_normal_approximation(seed: int) -> None:
    # Success rates out of 30 trials: differences are multiples of 1/30, with ties and zeros.
    rng = np.random.default_rng(seed)
    hc = rng.binomial(30, 0.6, 10) / 30
    rc = rng.binomial(30, 0.45, 10) / 30
    ours = st.wilcoxon_signed_rank(hc, rc)
    d = hc - rc
    if np.all(d == 0):
        pytest.skip("generated no differences")
    ref = stats.wilcoxon(hc, rc, zero_method="wilcox", method="approx")
    assert ours.statistic == pytest.approx(ref.statistic)
    if ours.method == "normal":
        assert ours.p_value == pytest.approx(ref.pvalue, rel=1e-9)
    else:
        exact = stats.wilcoxon(d[d != 0], method="exact")
        assert ours.p_value == pytest.approx(exact.pvalue, rel=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n", [4, 10, 200])
def test_pearson_matches_scipy(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, n)
    y = 0.5 * x + rng.normal(0, 0.5, n)
    ours = st.pearson(x, y)
    ref = stats.pearsonr(x, y)
    ci = ref.confidence_interval(0.95)
    assert ours.r == pytest.approx(ref.statistic, rel=1e-9)
    assert ours.p_value == pytest.approx(ref.pvalue, rel=1e-7, abs=1e-300)
    assert ours.ci_low == pytest.approx(ci.low, rel=1e-9)
    assert ours.ci_high == pytest.approx(ci.high, rel=1e-9)


def test_identical_conditions_give_p_one_not_nan() -> None:
    # At 20 demonstrations HC and RC policies share their data: all differences are zero.
    a = [0.5, 0.6, 0.7, 0.4]
    t = st.paired_t_test(a, a)
    w = st.wilcoxon_signed_rank(a, a)
    assert (t.statistic, t.p_value) == (0.0, 1.0)
    assert "zero" in t.note
    assert w.p_value == 1.0
    assert w.n == 0


def test_constant_nonzero_difference_is_infinite_t() -> None:
    a = np.array([0.5, 0.6, 0.7])
    t = st.paired_t_test(a + 0.1, a)
    assert t.statistic == math.inf
    assert t.p_value == 0.0
    assert t.note


def test_too_few_pairs_are_nan_with_a_note() -> None:
    t = st.paired_t_test([0.4], [0.3])
    assert math.isnan(t.p_value)
    assert t.note
    assert math.isnan(st.welch_t_test([1.0], [1.0, 2.0]).p_value)
    r = st.pearson([1.0, 2.0], [2.0, 1.0])
    assert math.isnan(r.r)
    assert r.note
    assert math.isnan(st.pearson([1.0, 1.0, 1.0], [1.0, 2.0, 3.0]).r)
    assert math.isnan(st.wilcoxon_signed_rank([], []).p_value)


def test_paired_samples_must_have_equal_length() -> None:
    with pytest.raises(ValueError, match="length"):
        st.paired_t_test([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="finite"):
        st.paired_t_test([1.0, math.nan], [1.0, 2.0])


def test_holm_matches_hand_computation() -> None:
    adjusted = st.holm_adjust([0.01, math.nan, 0.04, 0.03])
    assert adjusted[0] == pytest.approx(0.03)
    assert math.isnan(adjusted[1])
    assert adjusted[3] == pytest.approx(0.06)
    assert adjusted[2] == pytest.approx(0.06)  # monotone: never below the previous step
