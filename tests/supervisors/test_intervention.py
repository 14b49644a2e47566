"""The synthetic intervention participant: takes over after its reaction delay when the
robot's command differs from its intent, drives, and hands back once the robot agrees."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from lfd_study.sim.rollout import Control, StatewisePolicy
from lfd_study.sim.state import SceneState
from lfd_study.supervisors.intervention import (
    InterventionParams,
    InterventionPolicy,
    intervention_stats,
)


class _Scripted(StatewisePolicy):
    """A policy whose control at step t is `schedule(t)` (the state is ignored)."""

    def __init__(self, schedule: Callable[[int], tuple[float, float]]) -> None:
        self.schedule = schedule
        self.t = 0

    def reset(self) -> None:
        self.t = 0

    def select_action(self, state: SceneState) -> Control:
        u = np.array(self.schedule(self.t), dtype=np.float64)
        self.t += 1
        return u


def _run(params: InterventionParams, robot_wrong: range, steps: int = 30) -> InterventionPolicy:
    robot = _Scripted(lambda t: (-1.0, 0.0) if t in robot_wrong else (0.5, 0.5))
    supervisor = _Scripted(lambda t: (0.5, 0.5))
    gated = InterventionPolicy(robot, supervisor, params)
    gated.reset()
    state = SceneState.__new__(SceneState)  # the scripted policies never look at it
    for _ in range(steps):
        gated.select_action(state)
    return gated


def test_takes_over_after_the_delay_and_hands_back_after_recovering() -> None:
    params = InterventionParams(
        threshold=0.5, delay_steps=2, hand_back_threshold=0.1, recover_steps=3, min_takeover_steps=1
    )
    gated = _run(params, range(10, 15))
    drivers = gated.drivers
    assert drivers[:12] == ["robot"] * 12  # noticed at 10, reacts 2 steps later
    # drives 12..14 (robot still wrong), then 15, 16, 17 agree: hands back after step 17
    assert drivers[12:18] == ["human"] * 6
    assert drivers[18:] == ["robot"] * 12
    assert all(g is not None for g, d in zip(gated.given, drivers, strict=True) if d == "human")
    assert all(g is None for g, d in zip(gated.given, drivers, strict=True) if d == "robot")
    np.testing.assert_allclose(gated.given[12], [0.5, 0.5])  # the person's intent is the label
    stats = intervention_stats(drivers)
    assert stats.takeovers == (6,)
    assert stats.rate == pytest.approx(6 / 30)


def test_a_robot_that_never_errs_is_never_taken_over_and_params_are_checked() -> None:
    gated = _run(InterventionParams(), range(0))
    assert set(gated.drivers) == {"robot"}
    with pytest.raises(ValueError, match="threshold"):
        InterventionParams(threshold=-0.1)
    with pytest.raises(ValueError, match="delay_steps"):
        InterventionParams(delay_steps=-1)
    with pytest.raises(ValueError, match="unknown"):
        InterventionParams.from_json({"thresh": 1.0})
    assert InterventionParams.from_json(InterventionParams().to_json()) == InterventionParams()
