"""Regression checks of RC's data: labels, images and replays line up with the states.

The first investigation of the RC collapse ruled out an alignment bug with these three
checks (2 832/2 832 labels, 3 466/3 466 images, 100/100 replays); they stay as tests.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lfd_study.learning.loops import Aggregate, LabelledTrajectory
from lfd_study.learning.observations import StatePolicy, render_observations
from lfd_study.learning.singulation import (
    CnnFitter,
    PolicyRoller,
    SupervisorLabeller,
    TrainingStateStream,
)
from lfd_study.sim.world import SingulationWorld
from lfd_study.supervisors import ScriptedSupervisor


def test_rc_labels_images_and_replays_match_the_stored_states(
    world_config: Any, supervisor_demos: list[Any], fast_policy_60: StatePolicy
) -> None:
    supervisor = ScriptedSupervisor(world_config)
    rollouts = PolicyRoller(world_config, TrainingStateStream(world_config, 3)).rollout(
        fast_policy_60, 3, np.random.default_rng(0)
    )
    labels = SupervisorLabeller(supervisor).label(rollouts)
    # Every stored RC label is the supervisor's label of the state stored beside it.
    for states, controls in zip(rollouts, labels, strict=True):
        assert len(states) == len(controls) > 0
        for state, control in zip(states, controls, strict=True):
            assert np.array_equal(control, ScriptedSupervisor(world_config).select_action(state))
    # Replaying the policy from each initial state reproduces every stored state.
    for states in rollouts:
        world = SingulationWorld(world_config)
        world.reset_to(states[0])
        for t in range(len(states) - 1):
            world.step(fast_policy_60.select_action(states[t]))
            assert world.state() == states[t + 1]
    # Every dataset image is a fresh render of its state, with its label beside it.
    aggregate = Aggregate(list(supervisor_demos[:2]))
    for states, controls in zip(rollouts, labels, strict=True):
        aggregate.add(LabelledTrajectory(tuple(states), tuple(controls), "robot"))
    data = CnnFitter(world_config, "fast").dataset(aggregate)
    pairs = aggregate.pairs()
    fresh = render_observations([s for s, _ in pairs], world_config, data.resolution)
    assert np.array_equal(data.observations, fresh)
    assert np.array_equal(data.controls, np.array([u for _, u in pairs], np.float32))
