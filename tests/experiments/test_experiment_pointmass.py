"""Point mass (IV-B): LQR against the Riccati equation, least squares, and the RC stall."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lfd_study.experiments import pointmass as pm
from lfd_study.learning.loops import Aggregate


@pytest.mark.parametrize("mass", [1.0, 4.0])
def test_lqr_gain_solves_the_discrete_riccati_equation(mass: float) -> None:
    config = pm.PointMassConfig()
    a, b, q, r = pm.transition_matrix(), pm.control_matrix(mass), config.q, config.r
    k, p = pm.lqr_gain(a, b, q, r)
    residual = a.T @ p @ a - p - a.T @ p @ b @ np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a) + q
    assert np.max(np.abs(residual)) < 1e-8
    assert max(abs(np.linalg.eigvals(a - b @ k))) < 1.0  # the closed loop is stable
    # The axes are decoupled: the gain on x never looks at y.
    assert k[0, 1] == pytest.approx(0.0, abs=1e-9)
    assert k[0, 3] == pytest.approx(0.0, abs=1e-9)


def test_dynamics_and_regions() -> None:
    world = pm.PointMass(pm.PointMassConfig())
    assert world.region(np.array([12.5, 13.0, 0, 0])) == 1
    assert world.region(np.array([12.5, 11.0, 0, 0])) == 0
    assert world.region(np.array([-20.0, 20.0, 0, 0])) == 0
    quiet = pm.PointMass(pm.PointMassConfig(process_noise_var=0.0))
    state = np.array([13.0, 13.0, 1.0, -1.0])
    nxt = quiet.step(state, np.array([4.0, 8.0]), np.random.default_rng(0))
    np.testing.assert_allclose(nxt, [14.0, 12.0, 2.0, 1.0])  # mass 4 in region 2


def test_least_squares_recovers_the_region_1_gain_from_clean_labels() -> None:
    world = pm.PointMass(pm.PointMassConfig(label_noise_std=0.0))
    supervisor = pm.NoisySupervisor(world, np.random.default_rng(1))
    data = Aggregate(supervisor.demonstrate(1, np.random.default_rng(2)))
    policy = pm.LeastSquaresFitter(world).fit(data, None)
    np.testing.assert_allclose(policy.gain, -world.gains[0], atol=1e-8)


def test_supervisor_cost_is_the_same_under_common_noise() -> None:
    world = pm.PointMass(pm.PointMassConfig())
    noise = np.random.default_rng(0).normal(0, world.noise_std, (5, 35, 4))
    sup_cost, visited = world.batch_cost(None, noise)
    robot_cost, _ = world.batch_cost(-world.gains[0], noise)
    np.testing.assert_allclose(sup_cost, robot_cost)  # the supervisor never leaves region 1
    assert not visited.any()


def test_quick_run_hc_converges_and_rc_is_held_back_by_region_2_labels() -> None:
    config = pm.PointMassExperimentConfig(trials=30, iterations=12, eval_rollouts=10)
    result = pm.run_pointmass(config, np.random.default_rng(0))
    assert (result.region2_pairs["hc"] == 0).all()
    tainted = result.region2_pairs["rc"] > 0
    assert tainted.any()
    final_rc = result.performance["rc"][:, -1]
    assert final_rc[tainted].mean() < final_rc[~tainted].mean() - 0.3
    assert result.performance["hc"][:, -1].mean() > 0.9
    assert result.performance["hc"][:, -1].mean() > final_rc.mean()


def test_bimodality_coefficient_matches_its_formula_and_separates_shapes() -> None:
    from scipy import stats

    rng = np.random.default_rng(0)
    bell = rng.normal(0.9, 0.05, 400)
    two = np.concatenate([rng.normal(0.98, 0.01, 240), rng.normal(0.3, 0.1, 160)])
    for values in (bell, two):
        g, k, n = stats.skew(values, bias=False), stats.kurtosis(values, bias=False), values.size
        expected = (g * g + 1) / (k + 3 * (n - 1) ** 2 / ((n - 2) * (n - 3)))
        assert pm.bimodality_coefficient(values) == pytest.approx(expected)
    assert pm.distribution(bell)["bimodal"] is False
    # Skewed with a few outliers: Sarle's b is high, but 1 % is not a mode.
    outliers = np.concatenate([rng.normal(0.98, 0.01, 396), [0.01, 0.02, 0.03, 0.02]])
    assert pm.bimodality_coefficient(outliers) > pm.BIMODALITY_THRESHOLD  # type: ignore[operator]
    assert pm.distribution(outliers)["bimodal"] is False
    shape = pm.distribution(two)
    assert shape["bimodal"] is True
    assert shape["low_mode_share"] == pytest.approx(np.mean(two < 0.5))


def test_summary_states_the_distribution_and_the_figure_draws_it(tmp_path: Path) -> None:
    """RC's per-trial final outcome is two modes (with and without region-2 data): the
    summary gives quantiles, the low mode's share and the bimodality verdict, and the
    distribution figure is written next to the curves."""
    config = pm.PointMassExperimentConfig(trials=30, iterations=12, eval_rollouts=10)
    result = pm.run_pointmass(config, np.random.default_rng(0))
    summary = result.summary()
    rc = summary["rc"]
    assert isinstance(rc, dict)
    final = result.performance["rc"][:, -1]
    spread = rc["final_distribution"]
    assert spread["quantiles_10_25_50_75_90"][2] == pytest.approx(np.median(final), abs=1e-4)
    assert spread["low_mode_share"] == pytest.approx(np.mean(final < 0.5), abs=1e-4)
    assert spread["bimodal"] is True
    hc = summary["hc"]
    assert isinstance(hc, dict)
    assert hc["final_distribution"]["bimodal"] is False
    paths = pm.write_outputs(result, tmp_path)
    assert paths["distribution_png"] == tmp_path / "pointmass_distribution.png"
    assert paths["distribution_png"].stat().st_size > 10_000
