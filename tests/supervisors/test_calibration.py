"""Calibration recovers the parameters it simulated with, and the defaults reproduce the
paper's consistency pair (Pearson 0.60 rotation, 0.22 translation)."""

from __future__ import annotations

import numpy as np
import pytest

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import training_states
from lfd_study.supervisors import ScriptedSupervisor
from lfd_study.supervisors.calibration import (
    calibrate,
    consistency_pearson,
    label_bias,
    simulate_consistency,
)
from lfd_study.supervisors.participants import ParticipantParams, RelabelParams, TeleopParams

#: Stated tolerances of the recovery test: delay and lag exactly; each SD within 15 % of the
#: truth; the near-contact gain within ±0.6; the missing rate within ±0.03 — on 24
#: simulated demonstrations (~800 frames), about the paper's consistency study (5 × 5).
SD_REL_TOL = 0.15
GAIN_ABS_TOL = 0.6
MISSING_ABS_TOL = 0.03

KNOWN = ParticipantParams(
    TeleopParams(rotation_sd=0.15, extension_sd=0.08, delay_steps=3),
    RelabelParams(rotation_sd=0.5, extension_sd=0.7, contact_gain=1.5, lag_steps=1, missing_p=0.05),
    spread=0.0,
)


@pytest.fixture(scope="module")
def config() -> WorldConfig:
    return WorldConfig()


def _study(
    config: WorldConfig, params: ParticipantParams, people: int, each: int, seed: int
) -> list:  # type: ignore[type-arg]
    starts = training_states(config, 900 + seed, people * each)
    groups = [starts[i * each : (i + 1) * each] for i in range(people)]
    return simulate_consistency(
        config, ScriptedSupervisor(config), params, groups, np.random.default_rng(seed)
    )


def test_calibration_recovers_known_parameters(config: WorldConfig) -> None:
    data = _study(config, KNOWN, people=4, each=6, seed=1)
    # The fit must not see the intent the simulation kept: it recomputes it from the states.
    blind = [type(t)(t.participant, t.states, t.teleop, t.relabel) for t in data]
    fitted = calibrate(blind, config, ScriptedSupervisor(config)).params
    assert fitted.teleop.delay_steps == KNOWN.teleop.delay_steps
    assert fitted.relabel.lag_steps == KNOWN.relabel.lag_steps
    for got, want in (
        (fitted.teleop.sd, KNOWN.teleop.sd),
        (fitted.relabel.sd, KNOWN.relabel.sd),
    ):
        assert got == pytest.approx(want, rel=SD_REL_TOL)
    assert fitted.relabel.contact_gain == pytest.approx(1.5, abs=GAIN_ABS_TOL)
    assert fitted.relabel.missing_p == pytest.approx(0.05, abs=MISSING_ABS_TOL)
    assert fitted.spread < 0.25  # no heterogeneity simulated: only sampling spread


def test_censoring_is_what_keeps_the_clipped_axis_unbiased(config: WorldConfig) -> None:
    """The supervisor pushes at full extension most of the time, so most extension labels
    are clipped at +1; a plain SD of the residuals would read far less noise than there is."""
    flat = ParticipantParams(
        KNOWN.teleop, RelabelParams(0.5, 0.7, contact_gain=0.0, lag_steps=1), spread=0.0
    )
    data = _study(config, flat, people=2, each=4, seed=2)
    fitted = calibrate(data, config, ScriptedSupervisor(config)).params
    residuals = np.concatenate(
        [t.relabel[1:] - t.intended[:-1] for t in data]  # lag 1
    )
    naive = float(np.nanstd(residuals[:, 1]))
    assert naive < 0.8 * KNOWN.relabel.extension_sd
    assert fitted.relabel.extension_sd == pytest.approx(0.7, rel=SD_REL_TOL)


@pytest.mark.slow
def test_defaults_reproduce_the_papers_consistency_pair(config: WorldConfig) -> None:
    """16 simulated participants × 12 demonstrations (~6 600 frames), pooled as the paper
    pooled its 5 × 5: within ±0.05 of 0.60 / 0.22. One study of 12 × 8 (~3 300 frames)
    varied by SD ≈ 0.035 in translation between seeds (0.17–0.25), because the extension
    correlation rests on the few frames where the supervisor does not push at full speed;
    twice the frames keep ±0.05 at about 2 SD of the estimate instead of 1.4."""
    data = _study(config, ParticipantParams(), people=16, each=12, seed=3)
    rotation, translation = consistency_pearson(data)
    assert rotation == pytest.approx(0.60, abs=0.05)
    assert translation == pytest.approx(0.22, abs=0.05)
    # Zero-mean noise: rotation labels are unbiased. On states v5 the supervisor's
    # extension intent sits at either bound (pushing out, retracting towards a pile behind
    # the gripper), so what the interface's clip removes at the two bounds mostly cancels:
    # −0.06 measured (on v2, where it pushed out at +1 most of the time: −0.3 to −0.4).
    bias_rotation, bias_extension = label_bias(data)
    assert abs(bias_rotation) < 0.03
    assert -0.15 < bias_extension < 0.0
