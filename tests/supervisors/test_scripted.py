from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import benchmark_states, held_out_states
from lfd_study.sim.rollout import label_episode, rollout
from lfd_study.sim.state import ObjectState, RobotState, SceneState
from lfd_study.sim.success import is_singulated
from lfd_study.sim.world import SingulationWorld
from lfd_study.supervisors import ScriptedSupervisor


@pytest.fixture(scope="module")
def config() -> WorldConfig:
    return WorldConfig()


@pytest.fixture(scope="module")
def supervisor(config: WorldConfig) -> ScriptedSupervisor:
    return ScriptedSupervisor(config)


def test_succeeds_on_most_benchmark_states(
    config: WorldConfig, supervisor: ScriptedSupervisor
) -> None:
    # A slice of the benchmark set keeps the suite quick; the CLI runs all 200.
    states = benchmark_states(config)[:40]
    results = [rollout(supervisor, config, s) for s in states]
    assert np.mean([r.success for r in results]) >= 0.85
    assert all(r.steps <= config.horizon for r in results)


def test_labels_are_deterministic_and_bounded(
    config: WorldConfig, supervisor: ScriptedSupervisor
) -> None:
    demo = rollout(supervisor, config, held_out_states(config)[2]).pairs()
    states = [s for s, _ in demo]
    labels = label_episode(supervisor, states)
    again = ScriptedSupervisor(config).select_actions(states)
    for (_, control), label, repeat in zip(demo, labels, again, strict=True):
        assert np.array_equal(control, label)
        assert np.array_equal(label, repeat)
        assert np.all(np.abs(label) <= 1.0)


def test_gives_zero_control_once_singulated(
    config: WorldConfig, supervisor: ScriptedSupervisor
) -> None:
    square = ((-3.0, -3.0), (3.0, -3.0), (3.0, 3.0), (-3.0, 3.0))
    state = SceneState(
        step=0,
        robot=RobotState(0.0, 25.0, (60.0, 25.0)),
        objects=(ObjectState(square, (40.0, 60.0), 0.0), ObjectState(square, (80.0, 60.0), 0.0)),
    )
    assert np.array_equal(supervisor.select_action(state), np.zeros(2))


def _shifted(state: SceneState, dx: float, dy: float) -> SceneState:
    objects = tuple(
        replace(o, position=(o.position[0] + dx, o.position[1] + dy)) for o in state.objects
    )
    return replace(state, objects=objects)


def _odd_states(config: WorldConfig) -> list[SceneState]:
    """Unsingulated states a poor robot reaches: piles shoved about, the arm at its limits,
    the tip in the pile."""
    rng = np.random.default_rng(8)
    pile = held_out_states(config)[4]
    odd = [_shifted(pile, -35.0, 0.0), _shifted(pile, 30.0, 25.0)]
    for start in held_out_states(config)[:3]:
        world = SingulationWorld(config)
        world.reset_to(start)
        for control in rng.uniform(-1, 1, (150, 2)) + np.array([0.0, 0.6]):
            world.step(control)
            if world.step_count % 30 == 0:
                odd.append(world.state())
        for _ in range(60):
            world.step(np.array([1.0, 1.0]))
        odd.append(world.state())
    return [s for s in odd if not is_singulated(s, config)]


def test_labels_odd_states_sensibly(config: WorldConfig, supervisor: ScriptedSupervisor) -> None:
    for state in _odd_states(config):
        label = supervisor.select_action(state)
        assert label.shape == (2,)
        assert np.all(np.isfinite(label))
        assert np.all(np.abs(label) <= 1.0)


def test_recovers_from_odd_states(config: WorldConfig, supervisor: ScriptedSupervisor) -> None:
    odd = _odd_states(config)
    assert len(odd) >= 6
    recovered = [rollout(supervisor, config, s).success for s in odd]
    assert np.mean(recovered) >= 0.6
