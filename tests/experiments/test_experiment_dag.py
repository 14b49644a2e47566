"""DAG counter-example (V): the proof's dynamics, labels, bounds and the measured rates."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binom

from lfd_study.experiments import dag


def test_dynamics_follow_the_proof() -> None:
    rng = np.random.default_rng(0)
    assert all(dag.step(dag.ROOT, "R", 0.25, rng) == "R" for _ in range(200))
    assert dag.step("L", "R", 0.25, rng) == "LR"
    assert dag.step("R", "L", 0.25, rng) == "RL"
    n = 20_000
    slips = sum(dag.step(dag.ROOT, "L", 0.25, rng) == "R" for _ in range(n))
    assert slips / n == pytest.approx(0.25, abs=4 * math.sqrt(0.25 * 0.75 / n))


def test_supervisor_is_greedy_and_its_labels_are_lll_or_lrr() -> None:
    assert dag.supervisor(dag.ROOT) == "L"
    assert all(dag.supervisor(n) == "L" for n in ("L", "LL", "LR"))
    assert all(dag.supervisor(n) == "R" for n in ("R", "RL", "RR"))
    demos = dag.DagSupervisor(0.25).demonstrate(200, np.random.default_rng(1))
    assert {d.controls for d in demos} == {("L", "L", "L"), ("L", "R", "R")}
    rollout = dag.DagRoller(0.25).rollout(dag.ConstantPolicy("R"), 1, np.random.default_rng(2))
    assert rollout == [["", "R", "RR"]]
    assert dag.DagSupervisor(0.25).label(rollout) == [("L", "R", "R")]


def test_l_is_the_unique_minimiser_of_expected_loss_and_the_better_policy() -> None:
    assert dag.expected_loss("L", 0.25) == pytest.approx(0.5)
    assert dag.expected_loss("R", 0.25) == 1.0
    rng = np.random.default_rng(3)
    for theta, loss in (("L", 0.5), ("R", 1.0)):
        policy = dag.ConstantPolicy(theta)  # type: ignore[arg-type]
        losses = [
            sum(dag.supervisor(s) != theta for s in dag.roll(policy.select_action, 0.25, rng))
            for _ in range(4000)
        ]
        assert np.mean(losses) == pytest.approx(loss, abs=0.05)


def test_majority_vote_breaks_ties_towards_l() -> None:
    from lfd_study.learning.loops import Aggregate, LabelledTrajectory

    tie: Aggregate[dag.Node, dag.Action] = Aggregate(
        [
            LabelledTrajectory(("", "R", "RR"), ("L", "R", "R"), "supervisor"),
            LabelledTrajectory(("", "L", "LL"), ("L", None, None), "robot"),
        ]
    )
    assert tie.n_pairs == 4  # unlabelled states are dropped, not counted
    assert dag.MajorityFitter().fit(tie, None).action == "L"


def test_bounds() -> None:
    for m in range(1, 21):
        tail = dag.binomial_tail(m, 0.25)
        direct = sum(binom.pmf(k, m, 0.25) for k in range(m + 1) if k > 3 * m / 4)
        assert tail == pytest.approx(direct, rel=1e-9)
        assert dag.slud_bound(m, 0.25) <= tail
        assert dag.paper_bound(m) <= dag.slud_bound(m, 0.25)
        assert dag.exact_rc_failure(m, 0.25, 0) == pytest.approx(tail)
        assert dag.exact_rc_failure(m, 0.25, 10) >= tail
    assert dag.binomial_tail(1, 0.25) == pytest.approx(0.25)


def test_quick_run_rc_fails_sometimes_and_less_with_more_demos_hc_never() -> None:
    config = dag.DagExperimentConfig(max_initial_demos=8, seeds=400, iterations=10)
    result = dag.run_dag(config, np.random.default_rng(0))
    rows = result.rows()
    n = config.seeds
    for row in rows:
        for measured, exact in (
            ("rc_initial_wrong", "binomial_tail"),
            ("rc_final_wrong", "rc_final_wrong_exact"),
        ):
            p = row[exact]
            assert row[measured] == pytest.approx(p, abs=4 * math.sqrt(p * (1 - p) / n) + 1e-3)
    # R is absorbing for RC: once its vote is R it never leaves.
    assert (result.rc_final_wrong >= result.rc_initial_wrong).all()
    assert result.rc_final_wrong[0].mean() > 0.15
    assert result.rc_final_wrong[0].mean() > result.rc_final_wrong[-1].mean()
    assert not result.hc_final_wrong.any()


def test_summary_and_figure_carry_the_exact_final_probabilities(tmp_path: Path) -> None:
    """The exact final failure (not only the first-vote tail, its lower bound) is in the
    summary JSON and drawn in the figure; with K > 0 iterations the two differ."""
    config = dag.DagExperimentConfig(max_initial_demos=4, seeds=50, iterations=10)
    result = dag.run_dag(config, np.random.default_rng(1))
    by_m = result.summary()["by_m"]
    assert isinstance(by_m, dict)
    for m in range(1, 5):
        row = by_m[str(m)]
        assert row["rc_final_wrong_exact"] == pytest.approx(
            dag.exact_rc_failure(m, 0.25, 10), abs=1e-5
        )
        assert row["hc_final_wrong_exact"] == pytest.approx(
            dag.binomial_tail(m + 10, 0.25), abs=1e-5
        )
        assert row["rc_final_wrong_exact"] >= row["binomial_tail"]
    assert any(
        by_m[str(m)]["rc_final_wrong_exact"] > by_m[str(m)]["binomial_tail"] + 1e-3
        for m in range(1, 5)
    )
    paths = dag.write_outputs(result, tmp_path)
    assert paths["png"].stat().st_size > 0
