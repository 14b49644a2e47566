"""Stalled steps, retreat labels and label conflicts count what they say."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from lfd_study.learning.diagnostics import (
    RETREAT_EXTENSION,
    label_conflicts,
    retreat_fraction,
    stalled_steps,
)
from lfd_study.learning.loops import LabelledTrajectory
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import held_out_states
from lfd_study.sim.rollout import Rollout
from lfd_study.sim.state import SceneState


def _moved(state: SceneState, dy: float) -> SceneState:
    x, y = state.robot.gripper_position
    return replace(state, robot=replace(state.robot, gripper_position=(x, y + dy)))


def test_label_conflicts_pair_near_identical_frames_with_opposite_labels() -> None:
    config = WorldConfig()
    a, far = held_out_states(config)[:2]
    advance, retreat = np.array([0.0, 1.0]), np.array([0.0, -1.0])
    trajectories = [
        LabelledTrajectory((a,), (advance,), "supervisor"),
        LabelledTrajectory((_moved(a, 0.01), far), (retreat, retreat), "robot"),
    ]
    found = label_conflicts(trajectories, config)
    assert (found.near_pairs, found.conflicting, found.fraction) == (1, 1, 1.0)
    agreeing = [trajectories[0], LabelledTrajectory((a,), (advance * 0.9,), "robot")]
    assert label_conflicts(agreeing, config).conflicting == 0


def test_retreat_fraction_and_stalled_steps() -> None:
    config = WorldConfig()
    s = held_out_states(config)[0]
    labels = (np.array([0.0, 1.0]), np.array([0.3, RETREAT_EXTENSION - 0.01]), None)
    trajectory = LabelledTrajectory((s, s, s), labels, "robot")
    assert retreat_fraction([trajectory]) == 0.5  # the unlabelled state is not counted
    rollout = Rollout((s, _moved(s, 1.0), _moved(s, 1.0), _moved(s, 1.01)), np.zeros((3, 2)), None)
    assert stalled_steps([rollout]) == 2
