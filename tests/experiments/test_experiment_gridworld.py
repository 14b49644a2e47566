"""Grid world (IV-A): value iteration, the slip model, exact evaluation, and Fig. 2's shape."""

from __future__ import annotations

import numpy as np
import pytest

from lfd_study.experiments import gridworld as gw


def corridor(width: int, goal: int, slip: float, start: int = 0) -> gw.GridWorld:
    rewards = np.zeros(width)
    rewards[goal] = 10.0
    return gw.GridWorld.build(width, 1, rewards, start, slip)


def test_transitions_are_distributions_with_the_slip_spread_over_the_other_actions() -> None:
    world = gw.GridWorld.build(3, 3, np.zeros(9), 0, 0.16)
    np.testing.assert_allclose(world.transitions.sum(axis=2), 1.0)
    centre = 4  # (1, 1): every action leads somewhere different
    right = world.transitions[1, centre]
    assert right[5] == pytest.approx(0.84)
    for other in (3, 7, 1, 4):  # left, forward, backward, stay
        assert right[other] == pytest.approx(0.04)


def test_value_iteration_matches_a_hand_solved_two_cell_corridor() -> None:
    """Cells A | G, slip p, γ: from A, Right reaches G w.p. 1 − p (all slips stay in A);
    from G, Stay leaves to A only by the Left slip (p/4). With reward on arrival:
        V_A = (1 − p)(10 + γ V_G) + p γ V_A
        V_G = (1 − p/4)(10 + γ V_G) + (p/4) γ V_A
    """
    p, gamma = 0.16, 0.95
    world = corridor(2, goal=1, slip=p)
    values, policy = gw.value_iteration(world, gamma)
    system = np.array(
        [[1 - p * gamma, -(1 - p) * gamma], [-(p / 4) * gamma, 1 - (1 - p / 4) * gamma]]
    )
    expected = np.linalg.solve(system, np.array([(1 - p) * 10, (1 - p / 4) * 10]))
    np.testing.assert_allclose(values, expected, rtol=1e-8)
    assert gw.ACTIONS[policy[0]] == "right"


def test_value_iteration_without_slip_walks_to_the_goal_and_stays() -> None:
    gamma = 0.9
    world = corridor(3, goal=2, slip=0.0)
    values, policy = gw.value_iteration(world, gamma)
    v_goal = 10 / (1 - gamma)
    np.testing.assert_allclose(values, [gamma * v_goal, v_goal, v_goal], rtol=1e-8)
    assert [gw.ACTIONS[a] for a in policy[:2]] == ["right", "right"]
    # At the goal Right (into the wall) and Stay tie; ties go to the lower index.
    assert gw.ACTIONS[policy[2]] == "right"


def test_expected_return_is_exact() -> None:
    world = corridor(3, goal=2, slip=0.0)
    right = np.ones(3, dtype=int)
    assert gw.expected_return(world, right, horizon=4) == pytest.approx(30.0)  # 0, 10, 10, 10
    slippery = corridor(3, goal=2, slip=0.16)
    _, policy = gw.value_iteration(slippery, 0.95)
    rng = np.random.default_rng(0)
    horizon, n = 6, 4000
    returns = [
        sum(
            slippery.rewards[c]
            for c in gw._roll(slippery, gw.TablePolicy(policy).select_action, horizon + 1, rng)[1:]
        )
        for _ in range(n)
    ]
    exact = gw.expected_return(slippery, policy, horizon)
    assert np.mean(returns) == pytest.approx(exact, abs=4 * np.std(returns) / np.sqrt(n))


def test_random_world_has_the_papers_composition() -> None:
    config = gw.GridConfig()
    world, supervisor = gw.random_world(config, np.random.default_rng(3))
    assert world.n_cells == 225
    assert (world.rewards == -10).sum() == 18
    assert (world.rewards == 10).sum() == 1
    assert world.rewards[world.start] == 0
    assert gw.expected_return(world, supervisor, config.horizon) >= config.min_supervisor_return


def test_quick_run_shows_fig2s_direction() -> None:
    config = gw.GridExperimentConfig(environments=8, demo_counts=(1, 4, 10, 20))
    result = gw.run_gridworld(config, np.random.default_rng(0))
    final = {key: values[:, -1].mean() for key, values in result.performance.items()}
    first = {key: values[:, 0].mean() for key, values in result.performance.items()}
    # Shared first demonstration: HC and RC start from the same policy.
    for setting in ("linear_svm", "tree", "noisy_tree"):
        assert first[setting, "hc"] == pytest.approx(first[setting, "rc"])
    assert final["linear_svm", "rc"] > final["linear_svm", "hc"] + 0.2
    assert abs(final["tree", "rc"] - final["tree", "hc"]) < 0.05
    assert final["tree", "hc"] > 0.95
    for algorithm in ("hc", "rc"):
        assert final["noisy_tree", algorithm] > first["noisy_tree", algorithm] + 0.2
    rows = result.rows()
    assert len(rows) == 3 * 2 * 4
