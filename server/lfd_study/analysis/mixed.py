"""Secondary analysis: a mixed-effects logistic model of every held-out trial.

The primary test averages each participant's 30 trials into one success rate and compares
rates in pairs. That discards what the trials share: some held-out states are hard for
every policy, some participants teach better than others in both conditions. The model

    logit P(success of participant i's policy on state s) = β₀ + β·HC + u_i + v_s,
    u_i ~ N(0, σ_p²), v_s ~ N(0, σ_s²)

is fitted at each demonstration count, with crossed random intercepts for participant and
state, and β (the HC − RC log-odds ratio) reported with its 95 % interval.

Which statsmodels estimator, and why: statsmodels' only GLMM for binary outcomes is
`BinomialBayesMixedGLM`. Of its two fits we use `fit_vb` (mean-field variational Bayes).
`fit_map` (Laplace at the posterior mode) did not converge on any simulated study of this
size we tried (|gradient| 1e4–4e6) and drove the variance components to zero — the joint
mode of random effects and their log-SDs degenerates there, a known property of MAP for
hierarchical models. Mean-field VB, however, ignores posterior correlations, and on the
same simulated studies its posterior SD of β was 25–30 % smaller than the standard error of
a logistic GLM with participant and state as *fixed* effects (whose β agreed with VB's
within 0.1). So the result carries both: the VB posterior (mean ± 1.96 SD, a credible
interval under statsmodels' default N(0, 2²) priors) and that fixed-effects GLM's Wald
interval, the wider and the one to quote. A GEE would give a population-averaged odds
ratio and no random effect; the brief asks for the participant-level model.
"""

from __future__ import annotations

import math
import warnings
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

from lfd_study.analysis.inputs import TrialOutcome

Z_95 = 1.959963984540054


@dataclass(frozen=True)
class MixedLogitResult:
    """β = HC − RC log-odds of success on one held-out trial, from the mixed model."""

    n_demos: int
    n_trials: int
    n_participants: int
    n_states: int
    log_odds_hc_minus_rc: float
    sd: float
    ci_low: float
    ci_high: float
    participant_sd: float
    state_sd: float
    glm_log_odds: float
    glm_ci_low: float
    glm_ci_high: float
    note: str = ""

    @property
    def odds_ratio(self) -> float:
        """exp(β): how many times higher the odds of success are under HC."""
        return math.exp(self.log_odds_hc_minus_rc) if math.isfinite(self.sd) else math.nan


def _undefined(n_demos: int, rows: Sequence[TrialOutcome], note: str) -> MixedLogitResult:
    nan = math.nan
    participants = {r.participant for r in rows}
    states = {r.state for r in rows}
    return MixedLogitResult(
        n_demos,
        len(rows),
        len(participants),
        len(states),
        log_odds_hc_minus_rc=nan,
        sd=nan,
        ci_low=nan,
        ci_high=nan,
        participant_sd=nan,
        state_sd=nan,
        glm_log_odds=nan,
        glm_ci_low=nan,
        glm_ci_high=nan,
        note=note,
    )


def fit_mixed_logit(n_demos: int, rows: Sequence[TrialOutcome]) -> MixedLogitResult:
    """Fit the model to the trials of one demonstration count (see the module docstring).

    Undefined, with a note, when a condition is missing, when HC and RC trials are
    identical trial by trial (the shared first policy: there is no contrast to estimate),
    or when every trial has the same outcome (no variation for a logistic model).
    """
    conditions = {r.condition for r in rows}
    if conditions != {"HC", "RC"}:
        return _undefined(n_demos, rows, "needs trials of both conditions")
    outcome = {(r.participant, r.condition, r.state): r.success for r in rows}
    if all(outcome.get((p, "RC", s)) == v for (p, c, s), v in outcome.items() if c == "HC") and all(
        outcome.get((p, "HC", s)) == v for (p, c, s), v in outcome.items() if c == "RC"
    ):
        return _undefined(n_demos, rows, "HC and RC trials are identical")
    if len({r.success for r in rows}) < 2:
        return _undefined(n_demos, rows, "every trial has the same outcome")
    # Imported here: pandas and statsmodels cost a second to import, and only this needs them.
    import numpy as np
    import pandas as pd
    import statsmodels.api as sm
    from statsmodels.genmod.bayes_mixed_glm import BinomialBayesMixedGLM

    frame = pd.DataFrame(
        {
            "success": [int(r.success) for r in rows],
            "hc": [int(r.condition == "HC") for r in rows],
            "participant": [r.participant for r in rows],
            "state": [str(r.state) for r in rows],
        }
    )
    components = {"participant": "0 + C(participant)", "state": "0 + C(state)"}
    if frame["state"].nunique() < 2:
        del components["state"]
    model = BinomialBayesMixedGLM.from_formula("success ~ hc", components, frame)
    fixed = "success ~ hc + " + " + ".join(f"C({name})" for name in components)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = model.fit_vb()
        glm = sm.GLM.from_formula(fixed, frame, family=sm.families.Binomial()).fit()
    glm_beta, glm_se = float(glm.params["hc"]), float(glm.bse["hc"])
    index = list(model.exog_names).index("hc")
    beta = float(fit.fe_mean[index])
    sd = float(fit.fe_sd[index])
    log_sds = dict(zip(model.vcp_names, np.asarray(fit.vcp_mean, dtype=float), strict=True))
    note = "; ".join(dict.fromkeys(str(w.message).split("\n")[0] for w in caught))
    return MixedLogitResult(
        n_demos=n_demos,
        n_trials=len(rows),
        n_participants=int(frame["participant"].nunique()),
        n_states=int(frame["state"].nunique()),
        log_odds_hc_minus_rc=beta,
        sd=sd,
        ci_low=beta - Z_95 * sd,
        ci_high=beta + Z_95 * sd,
        participant_sd=math.exp(log_sds["participant"]),
        state_sd=math.exp(log_sds["state"]) if "state" in log_sds else math.nan,
        glm_log_odds=glm_beta,
        glm_ci_low=glm_beta - Z_95 * glm_se,
        glm_ci_high=glm_beta + Z_95 * glm_se,
        note=note,
    )


def mixed_logit_by_demos(trials: Sequence[TrialOutcome]) -> tuple[MixedLogitResult, ...]:
    """The model at every demonstration count that has trials."""
    by_count: dict[int, list[TrialOutcome]] = defaultdict(list)
    for trial in trials:
        by_count[trial.n_demos].append(trial)
    return tuple(fit_mixed_logit(n, by_count[n]) for n in sorted(by_count))
