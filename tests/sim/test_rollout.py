"""The one rollout loop: its convention (states[0] initial, one state more than controls,
step t's state is the one its control was chosen in), lockstep batching, replay, reset."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest
from numpy.typing import NDArray

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import held_out_states
from lfd_study.sim.rollout import (
    Control,
    Policy,
    Rollout,
    StatewisePolicy,
    label_episode,
    replay,
    rollout,
    rollout_batch,
)
from lfd_study.sim.state import SceneState
from lfd_study.sim.world import SingulationWorld
from lfd_study.supervisors import ScriptedSupervisor


class Recording(StatewisePolicy):
    """A state-dependent policy (beyond the box, so clipping shows) that records its calls."""

    def __init__(self) -> None:
        self.seen: list[SceneState] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def select_action(self, state: SceneState) -> Control:
        self.seen.append(state)
        x, y = state.robot.gripper_position
        return np.array([1.7 * np.sin(0.3 * x + state.step), 0.4 + np.cos(0.2 * y)])


class Batched:
    """The same decisions, answered a batch at a time (what a network does)."""

    def __init__(self) -> None:
        self.inner = Recording()
        self.batch_sizes: list[int] = []

    def reset(self) -> None:
        self.inner.reset()

    def select_action(self, state: SceneState) -> Control:
        return self.inner.select_action(state)

    def select_actions(self, states: Sequence[SceneState]) -> NDArray[np.float64]:
        self.batch_sizes.append(len(states))
        return self.inner.select_actions(states)


def test_states_hold_the_initial_and_final_state_and_controls_were_chosen_in_them(
    config: WorldConfig, initial_state: SceneState
) -> None:
    policy = Recording()
    episode = rollout(policy, config, initial_state, horizon=12, stop_on_success=False)
    assert episode.steps == 12
    assert len(episode.states) == episode.steps + 1
    assert episode.initial_state is initial_state
    assert episode.visited == tuple(policy.seen)  # controls[t] was chosen seeing states[t]
    assert policy.resets == 1
    world = SingulationWorld(config)
    world.reset_to(initial_state)
    for t, (state, control) in enumerate(episode.pairs()):
        assert world.state() == state == episode.states[t]
        assert np.all(np.abs(control) <= 1.0), "the record holds what the world executed"
        world.step(control)
    assert world.state() == episode.final_state


def test_a_rollout_stops_at_success_and_says_when(config: WorldConfig) -> None:
    supervisor = ScriptedSupervisor(config)
    episode = rollout(supervisor, config, held_out_states(config)[1])
    assert episode.success
    assert episode.success_step == episode.steps
    longer = rollout(supervisor, config, held_out_states(config)[1], stop_on_success=False)
    assert longer.steps == config.horizon
    assert longer.success_step == episode.success_step
    assert longer.states[: episode.steps + 1] == episode.states


def test_batched_rollouts_equal_one_by_one(config: WorldConfig) -> None:
    states = held_out_states(config)[:5]
    policy = Batched()
    batched = rollout_batch(policy, config, states, horizon=15)
    assert policy.batch_sizes[0] == 5, "one call per step for the whole batch"
    assert policy.inner.resets == 1
    single = [rollout(Recording(), config, s, horizon=15) for s in states]
    for a, b in zip(batched, single, strict=True):
        assert a.states == b.states
        assert np.array_equal(a.controls, b.controls)
        assert a.success_step == b.success_step


def test_replay_rebuilds_every_state_from_the_initial_one(
    config: WorldConfig, initial_state: SceneState
) -> None:
    episode = rollout(Recording(), config, initial_state, horizon=20, stop_on_success=False)
    again = replay(config, initial_state, list(episode.controls))
    assert again.states == episode.states
    assert np.array_equal(again.controls, episode.controls)
    first = replay(config, initial_state, episode.controls[:7])
    assert first.final_state == episode.states[7]


def test_labels_belong_to_the_state_they_were_given_in(
    config: WorldConfig, initial_state: SceneState
) -> None:
    episode = rollout(Recording(), config, initial_state, horizon=6, stop_on_success=False)
    supervisor = ScriptedSupervisor(config)
    labels = label_episode(supervisor, episode.visited)
    assert len(labels) == episode.steps
    for state, label in zip(episode.visited, labels, strict=True):
        assert np.array_equal(label, supervisor.select_action(state))


def test_rollout_checks_its_convention() -> None:
    with pytest.raises(ValueError, match="need controls of shape"):
        Rollout((), np.zeros((0, 2)), None)
    state = held_out_states(WorldConfig())[0]
    with pytest.raises(ValueError, match="need controls of shape"):
        Rollout((state, state), np.zeros((2, 2)), None)


def test_every_driver_answers_the_policy_face(config: WorldConfig) -> None:
    assert isinstance(ScriptedSupervisor(config), Policy)
    assert isinstance(Batched(), Policy)
    assert not isinstance(lambda state: np.zeros(2), Policy)
