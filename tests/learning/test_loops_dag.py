"""learn_dagger / learn_hc on the DAG toy problem, where every count is known in advance.

With μ = 1/4 and m initial demonstrations of which Z > 3m/4 are {L, R, R}, the majority
vote is R; each RC rollout of R is labelled {L, R, R}, so after k iterations the aggregate
holds exactly 2(Z + k) R labels and 3(m − Z) + Z + k L labels, and the policy stays R.
HC, fed fresh supervisor demonstrations, overturns the same bad start and converges to L.
"""

from __future__ import annotations

import numpy as np
import pytest

from lfd_study.experiments import dag
from lfd_study.learning.loops import (
    Aggregate,
    LabelledTrajectory,
    Policy,
    learn_dagger,
    learn_hc,
)

MU = 0.25
LRR: LabelledTrajectory[dag.Node, dag.Action] = LabelledTrajectory(
    ("", "R", "RR"), ("L", "R", "R"), "supervisor"
)
LLL: LabelledTrajectory[dag.Node, dag.Action] = LabelledTrajectory(
    ("", "L", "LL"), ("L", "L", "L"), "supervisor"
)


class CountingFitter:
    """The majority vote, recording (#L, #R, trajectories, pairs) of every aggregate it sees."""

    def __init__(self) -> None:
        self.seen: list[tuple[int, int, int, int]] = []
        self.data: Aggregate[dag.Node, dag.Action] | None = None

    def fit(
        self, data: Aggregate[dag.Node, dag.Action], warm_start: Policy[dag.Node, dag.Action] | None
    ) -> dag.ConstantPolicy:
        labels = [u for _, u in data.pairs()]
        self.seen.append((labels.count("L"), labels.count("R"), data.n_trajectories, data.n_pairs))
        self.data = data
        return dag.MajorityFitter().fit(data, warm_start)


class ScriptedThenSupervisor:
    """Hands out fixed demonstrations first, then real supervisor ones."""

    def __init__(self, scripted: list[LabelledTrajectory[dag.Node, dag.Action]]) -> None:
        self.scripted = list(scripted)
        self.supervisor = dag.DagSupervisor(MU)

    def demonstrate(
        self, count: int, rng: np.random.Generator
    ) -> list[LabelledTrajectory[dag.Node, dag.Action]]:
        head, self.scripted = self.scripted[:count], self.scripted[count:]
        return head + self.supervisor.demonstrate(count - len(head), rng)


def initial(m: int, z: int) -> Aggregate[dag.Node, dag.Action]:
    return Aggregate([LRR] * z + [LLL] * (m - z))


@pytest.mark.parametrize(("m", "z"), [(1, 1), (4, 4), (8, 7), (12, 10)])
def test_rc_locks_onto_r_with_exactly_the_predicted_aggregate(m: int, z: int) -> None:
    assert z > 3 * m / 4
    fitter = CountingFitter()
    iterations = 15
    checkpoints = learn_dagger(
        dag.DagSupervisor(MU),
        dag.DagRoller(MU),
        dag.DagSupervisor(MU),
        fitter,
        initial_demos=m,
        iterations=iterations,
        rollouts_per_iteration=1,
        rng=np.random.default_rng(0),
        initial=initial(m, z),
    )
    assert [c.policy.select_action(dag.ROOT) for c in checkpoints] == ["R"] * (iterations + 1)
    assert [c.n_demos for c in checkpoints] == [m + k for k in range(iterations + 1)]
    assert [c.n_pairs for c in checkpoints] == [3 * (m + k) for k in range(iterations + 1)]
    expected = [
        (3 * (m - z) + z + k, 2 * (z + k), m + k, 3 * (m + k)) for k in range(iterations + 1)
    ]
    assert fitter.seen == expected
    assert fitter.data is not None
    added = fitter.data.trajectories[m:]
    assert len(added) == iterations
    assert all(t.driver == "robot" and t.states == ("", "R", "RR") for t in added)
    assert all(t.controls == ("L", "R", "R") for t in added)


def test_a_tied_first_vote_goes_to_l() -> None:
    m, z = 8, 6  # 12 L labels against 12 R labels
    fitter = CountingFitter()
    checkpoints = learn_dagger(
        dag.DagSupervisor(MU),
        dag.DagRoller(MU),
        dag.DagSupervisor(MU),
        fitter,
        initial_demos=m,
        iterations=0,
        rollouts_per_iteration=1,
        rng=np.random.default_rng(0),
        initial=initial(m, z),
    )
    assert fitter.seen == [(12, 12, 8, 24)]
    assert checkpoints[0].policy.select_action(dag.ROOT) == "L"


def test_rc_from_an_l_majority_labels_l_rollouts_lll_or_lrr() -> None:
    m = 6
    fitter = CountingFitter()
    learn_dagger(
        dag.DagSupervisor(MU),
        dag.DagRoller(MU),
        dag.DagSupervisor(MU),
        fitter,
        initial_demos=m,
        iterations=30,
        rollouts_per_iteration=2,
        rng=np.random.default_rng(5),
        initial=initial(m, 0),
    )
    assert fitter.data is not None
    added = fitter.data.trajectories[m:]
    assert len(added) == 60
    # An L rollout that slips at the root visits R and then RL (the robot keeps going
    # left) and the supervisor labels it {L, R, R}; otherwise it is {L, L, L}.
    outcomes = {(t.states, t.controls) for t in added}
    assert outcomes <= {(LLL.states, LLL.controls), (("", "R", "RL"), ("L", "R", "R"))}
    assert len(outcomes) == 2
    # The tallies the fitter saw are the sum of the per-trajectory labels.
    n_left = sum(t.controls.count("L") for t in fitter.data.trajectories)
    n_right = sum(t.controls.count("R") for t in fitter.data.trajectories)
    assert fitter.seen[-1] == (n_left, n_right, m + 60, 3 * (m + 60))


def test_hc_overturns_the_same_bad_start_and_converges_to_l() -> None:
    m, z = 8, 7
    scripted = [LRR] * z + [LLL] * (m - z)
    checkpoints = learn_hc(
        ScriptedThenSupervisor(scripted),
        CountingFitter(),
        [m, 50, 200, 800],
        np.random.default_rng(0),
    )
    assert checkpoints[0].policy.select_action(dag.ROOT) == "R"
    assert [c.policy.select_action(dag.ROOT) for c in checkpoints[1:]] == ["L", "L", "L"]
    assert checkpoints[-1].n_demos == 800
