"""How many participants a study needs to detect an HC − RC gap, and what no study can beat.

The comparison is a paired t-test on per-participant success rates, so its power is the
non-central t's: with n participants, effect δ (mean difference) and σ_d (SD of the
differences), the non-centrality is d_z·√n, d_z = δ/σ_d, on n − 1 degrees of freedom.

σ_d has a floor no participant pool can lower: each participant's success rate is a
binomial proportion over the held-out evaluation states, so even identical participants
differ by √(p_HC(1−p_HC)/m + p_RC(1−p_RC)/m) for m states. With m = 30 and the paper's 0.6
vs 0.4 that is ≈ 0.13 — between-participant variation adds to it. `PowerAnalysis` states
both: the participants needed at the assumed (or pilot) σ_d, and at the floor alone.

The assumptions come either from a pilot (a stored study: its observed mean difference and
SD at the largest demonstration count) or from the command line; the result says which.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from scipy import optimize, special

DEFAULT_ALPHA = 0.05
DEFAULT_POWER = 0.8
DEFAULT_TRIALS = 30
MAX_PARTICIPANTS = 100_000


def paired_t_power(d_z: float, n: int, alpha: float = DEFAULT_ALPHA) -> float:
    """Power of the two-sided paired (one-sample) t-test at standardised effect `d_z`."""
    if n < 2:
        raise ValueError("a paired t-test needs at least 2 participants")
    if not 0.0 < alpha < 1.0:
        raise ValueError("alpha must lie in (0, 1)")
    df = n - 1
    critical = float(special.stdtrit(df, 1.0 - alpha / 2.0))
    ncp = abs(d_z) * math.sqrt(n)
    upper = 1.0 - float(special.nctdtr(df, ncp, critical))
    lower = float(special.nctdtr(df, ncp, -critical))
    return min(1.0, upper + lower)


def participants_needed(
    d_z: float, *, alpha: float = DEFAULT_ALPHA, power: float = DEFAULT_POWER
) -> int | None:
    """The smallest n ≥ 2 whose power reaches `power`; None when d_z = 0 (never)."""
    if not 0.0 < power < 1.0:
        raise ValueError("power must lie in (0, 1)")
    if math.isnan(d_z) or d_z == 0.0:
        return None
    if math.isinf(d_z):
        return 2
    low, high = 2, 2
    while paired_t_power(d_z, high, alpha) < power:
        low, high = high, high * 2
        if high > MAX_PARTICIPANTS:
            return None
    while low < high:  # power grows with n: bisect for the first n that reaches it
        middle = (low + high) // 2
        if paired_t_power(d_z, middle, alpha) >= power:
            high = middle
        else:
            low = middle + 1
    return low


def largest_sd_for_power(
    effect: float, n: int, *, alpha: float = DEFAULT_ALPHA, power: float = DEFAULT_POWER
) -> float:
    """The SD of differences at which `n` participants still detect `effect` with `power`."""
    if effect == 0.0:
        return 0.0
    if paired_t_power(1e3, n, alpha) < power:
        return 0.0  # too few participants for any effect

    def gap(d_z: float) -> float:
        return paired_t_power(d_z, n, alpha) - power

    d_z = float(optimize.brentq(gap, 1e-9, 1e3, xtol=1e-12))
    return abs(effect) / d_z


def binomial_difference_sd(p_hc: float, p_rc: float, trials: int) -> float:
    """SD of one participant's HC − RC success-rate difference from binomial noise alone."""
    for p in (p_hc, p_rc):
        if not 0.0 <= p <= 1.0:
            raise ValueError("success probabilities must lie in [0, 1]")
    if trials < 1:
        raise ValueError("trials must be ≥ 1")
    return math.sqrt((p_hc * (1.0 - p_hc) + p_rc * (1.0 - p_rc)) / trials)


@dataclass(frozen=True)
class PowerAnalysis:
    """Participants needed for `power` at the assumed effect, and the binomial floor.

    `source` says where effect and SD came from ("assumed" or the pilot study and its
    demonstration count); `n_current` is the pilot's number of pairs (None if assumed).
    """

    source: str
    effect: float
    sd_difference: float
    alpha: float
    power: float
    trials: int
    p_hc: float
    p_rc: float
    d_z: float
    n_needed: int | None
    binomial_floor_sd: float
    n_needed_at_floor: int | None
    n_current: int | None
    power_at_current: float | None
    largest_sd_at_current: float | None


def power_analysis(
    *,
    effect: float,
    sd_difference: float,
    p_hc: float,
    p_rc: float,
    trials: int = DEFAULT_TRIALS,
    alpha: float = DEFAULT_ALPHA,
    power: float = DEFAULT_POWER,
    n_current: int | None = None,
    source: str = "assumed",
) -> PowerAnalysis:
    """The power analysis for one paired comparison of success rates."""
    if not (math.isfinite(sd_difference) and sd_difference >= 0.0):
        raise ValueError("the SD of the differences must be finite and non-negative")
    floor = binomial_difference_sd(p_hc, p_rc, trials)
    if sd_difference == 0.0:
        d_z = 0.0 if effect == 0.0 else math.copysign(math.inf, effect)
    else:
        d_z = effect / sd_difference
    at_floor = participants_needed(effect / floor, alpha=alpha, power=power) if floor else None
    current_power = largest = None
    if n_current is not None and n_current >= 2:
        current_power = paired_t_power(d_z, n_current, alpha) if math.isfinite(d_z) else 1.0
        largest = largest_sd_for_power(effect, n_current, alpha=alpha, power=power)
    return PowerAnalysis(
        source=source,
        effect=effect,
        sd_difference=sd_difference,
        alpha=alpha,
        power=power,
        trials=trials,
        p_hc=p_hc,
        p_rc=p_rc,
        d_z=d_z,
        n_needed=participants_needed(d_z, alpha=alpha, power=power),
        binomial_floor_sd=floor,
        n_needed_at_floor=at_floor,
        n_current=n_current,
        power_at_current=current_power,
        largest_sd_at_current=largest,
    )
