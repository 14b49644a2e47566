"""Effect sizes, confidence intervals, power and the mixed-effects model, checked against
scipy and statsmodels reference computations on generated data."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats
from statsmodels.stats.power import TTestPower

from lfd_study.analysis import paired, power
from lfd_study.analysis.inputs import TrialOutcome
from lfd_study.analysis.mixed import fit_mixed_logit

SEEDS = range(8)


def _pairs(seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.normal(0.6, 0.15, n)
    return a, a - rng.normal(0.1, 0.2, n)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n", [3, 10, 40])
def test_t_interval_and_d_z_match_scipy(seed: int, n: int) -> None:
    a, b = _pairs(seed, n)
    ours = paired.paired_difference(a, b)
    ref = stats.ttest_rel(a, b)
    ci = ref.confidence_interval(0.95)
    assert ours.t_ci_low == pytest.approx(ci.low, rel=1e-9)
    assert ours.t_ci_high == pytest.approx(ci.high, rel=1e-9)
    assert ours.d_z == pytest.approx(ref.statistic / math.sqrt(n), rel=1e-9)
    # The d_z interval's ends put the observed t at the 97.5 % / 2.5 % quantiles of the
    # non-central t with non-centrality d·√n (scipy.stats.nct as the reference).
    t = float(ref.statistic)
    assert stats.nct.cdf(t, n - 1, ours.d_z_ci_low * math.sqrt(n)) == pytest.approx(0.975, abs=1e-6)
    assert stats.nct.cdf(t, n - 1, ours.d_z_ci_high * math.sqrt(n)) == pytest.approx(
        0.025, abs=1e-6
    )


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n", [10, 30])
def test_bca_bootstrap_matches_scipy_within_resampling_error(seed: int, n: int) -> None:
    a, b = _pairs(seed, n)
    d = a - b
    ours = paired.paired_difference(a, b, resamples=40_000, seed=seed)
    ref = stats.bootstrap(
        (d,), np.mean, method="BCa", n_resamples=40_000, rng=np.random.default_rng(99 + seed)
    ).confidence_interval
    # Two independent 40 000-resample runs: their endpoints differ by resampling error only,
    # ~1 % of the standard error here; 5 % of it is a wide margin that a wrong bias or
    # acceleration term (shifts of 10–30 % of the SE) would not pass.
    se = float(np.std(d, ddof=1)) / math.sqrt(n)
    assert ours.bootstrap_ci_low == pytest.approx(ref.low, abs=0.05 * se)
    assert ours.bootstrap_ci_high == pytest.approx(ref.high, abs=0.05 * se)


def test_percentile_would_not_pass_for_skewed_data() -> None:
    """The BCa correction is really applied: on skewed data it differs from the plain
    percentile interval by more than the tolerance the scipy comparison uses."""
    rng = np.random.default_rng(3)
    d = rng.exponential(1.0, 15) - 0.5
    ours = paired.paired_difference(d, np.zeros_like(d), resamples=40_000)
    boot = d[np.random.default_rng(5).integers(0, 15, (40_000, 15))].mean(axis=1)
    low, high = np.percentile(boot, [2.5, 97.5])
    se = float(np.std(d, ddof=1)) / math.sqrt(15)
    assert (
        abs(ours.bootstrap_ci_low - low) > 0.05 * se
        or abs(ours.bootstrap_ci_high - high) > 0.05 * se
    )


def test_equal_differences_give_a_point_interval_and_a_note() -> None:
    shared = paired.paired_difference([0.5, 0.6, 0.7], [0.5, 0.6, 0.7])
    assert (shared.mean, shared.t_ci_low, shared.bootstrap_ci_high, shared.d_z) == (0, 0, 0, 0)
    assert shared.note == "all differences are equal"
    one = paired.paired_difference([0.5], [0.1])
    assert math.isnan(one.t_ci_low)
    assert one.note == "fewer than 2 pairs"


def test_compare_paired_carries_the_difference() -> None:
    a, b = _pairs(0, 10)
    c = paired.compare_paired(a, b)
    assert c.difference.mean == pytest.approx(c.paired_t.mean_difference)


@pytest.mark.parametrize("d_z", [0.2, 0.5, 0.94, 1.0, 1.2])
@pytest.mark.parametrize("n", [2, 5, 10, 30])
@pytest.mark.parametrize("alpha", [0.01, 0.05])
def test_power_matches_statsmodels(d_z: float, n: int, alpha: float) -> None:
    """(statsmodels returns NaN for power within ~1e-9 of 1, e.g. d_z 1.5 at n 30, α 0.01:
    the grid stays below that.)"""
    ref = TTestPower().power(effect_size=d_z, nobs=n, alpha=alpha, alternative="two-sided")
    assert power.paired_t_power(d_z, n, alpha) == pytest.approx(ref, rel=1e-7)
    assert power.paired_t_power(-d_z, n, alpha) == pytest.approx(ref, rel=1e-7)


@pytest.mark.parametrize("d_z", [0.3, 0.5, 0.8, 1.0, 1.2, 2.0])
def test_participants_needed_matches_statsmodels_solve_power(d_z: float) -> None:
    ref = TTestPower().solve_power(effect_size=d_z, alpha=0.05, power=0.8)
    assert power.participants_needed(d_z) == math.ceil(ref)
    assert power.participants_needed(0.0) is None


def test_binomial_floor_and_the_papers_gap() -> None:
    """The issue's numbers: 30 states at 0.6 vs 0.4 give a floor SD ≈ 0.13, and 10
    participants detect a 0.20 gap with 80 % power only while the SD stays ≤ ≈ 0.20."""
    floor = power.binomial_difference_sd(0.6, 0.4, 30)
    assert floor == pytest.approx(math.sqrt(0.48 / 30))
    assert floor == pytest.approx(0.126, abs=0.001)
    sd_max = power.largest_sd_for_power(0.2, 10)
    assert TTestPower().power(effect_size=0.2 / sd_max, nobs=10, alpha=0.05) == pytest.approx(0.8)
    assert 0.19 < sd_max < 0.21
    result = power.power_analysis(effect=0.2, sd_difference=0.25, p_hc=0.6, p_rc=0.4)
    assert result.n_needed == math.ceil(TTestPower().solve_power(0.8, alpha=0.05, power=0.8))
    assert result.n_needed_at_floor == math.ceil(
        TTestPower().solve_power(0.2 / floor, alpha=0.05, power=0.8)
    )


def _simulated_trials(
    seed: int, beta: float, participant_sd: float, participants: int = 12, states: int = 30
) -> list[TrialOutcome]:
    rng = np.random.default_rng(seed)
    difficulty = rng.normal(0.0, 0.5, states)
    rows = []
    for i in range(participants):
        skill = rng.normal(0.0, participant_sd)
        for condition, hc in (("HC", 1), ("RC", 0)):
            for s in range(states):
                eta = -0.2 + beta * hc + skill + difficulty[s]
                ok = bool(rng.random() < 1.0 / (1.0 + math.exp(-eta)))
                rows.append(TrialOutcome(f"P{i:02d}", condition, 60, s, ok))  # type: ignore[arg-type]
    return rows


def test_mixed_logit_recovers_a_known_effect() -> None:
    """Six simulated studies (β = 0.8 log-odds, participant SD 0.6, state SD 0.5): the VB
    estimate is unbiased within 0.15 on average, the fixed-effects GLM's 95 % intervals
    cover β in at least five of six, and the two estimators agree within 0.15."""
    estimates = [fit_mixed_logit(60, _simulated_trials(seed, 0.8, 0.6)) for seed in range(6)]
    mean = float(np.mean([e.log_odds_hc_minus_rc for e in estimates]))
    assert mean == pytest.approx(0.8, abs=0.15)
    covered = sum(e.glm_ci_low <= 0.8 <= e.glm_ci_high for e in estimates)
    assert covered >= 5
    assert all(abs(e.glm_log_odds - e.log_odds_hc_minus_rc) < 0.15 for e in estimates)
    # Twelve participants estimate their own spread coarsely: the mean over studies only.
    assert float(np.mean([e.participant_sd for e in estimates])) == pytest.approx(0.6, abs=0.2)


def test_mixed_logit_matches_statsmodels_glm_references() -> None:
    """Without participant or state variation, the mixed model's β is the plain logistic
    regression's (statsmodels Logit) up to the weak prior's shrinkage, and its fixed-effects
    interval is the Wald interval of a Logit with participant and state dummies."""
    import statsmodels.api as sm

    rng = np.random.default_rng(7)
    rows = [
        TrialOutcome(f"P{i}", c, 60, s, bool(rng.random() < (0.7 if c == "HC" else 0.45)))  # type: ignore[arg-type]
        for i in range(10)
        for c in ("HC", "RC")
        for s in range(30)
    ]
    ours = fit_mixed_logit(60, rows)
    x = sm.add_constant(np.array([1.0 if r.condition == "HC" else 0.0 for r in rows]))
    y = np.array([float(r.success) for r in rows])
    ref = sm.Logit(y, x).fit(disp=0)
    assert ours.log_odds_hc_minus_rc == pytest.approx(float(ref.params[1]), abs=0.1)
    # The fixed-effects check, rebuilt by hand: HC, intercept, participant and state dummies.
    participants = sorted({r.participant for r in rows})
    dummies = [[float(r.participant == p) for p in participants[1:]] for r in rows]
    states = [[float(r.state == s) for s in range(1, 30)] for r in rows]
    design = np.column_stack([x, np.array(dummies), np.array(states)])
    fe = sm.Logit(y, design).fit(disp=0)
    assert ours.glm_log_odds == pytest.approx(float(fe.params[1]), rel=1e-6)
    half = (ours.glm_ci_high - ours.glm_ci_low) / 2
    assert half == pytest.approx(1.959964 * float(fe.bse[1]), rel=1e-5)


def test_mixed_logit_is_undefined_when_the_conditions_share_their_trials() -> None:
    rows = [
        TrialOutcome("P1", c, 20, s, s % 3 == 0)  # type: ignore[arg-type]
        for c in ("HC", "RC")
        for s in range(30)
    ]
    result = fit_mixed_logit(20, rows)
    assert math.isnan(result.log_odds_hc_minus_rc)
    assert result.note == "HC and RC trials are identical"
