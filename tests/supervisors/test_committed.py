"""The committed supervisor: solves the task, never retracts the arm, labels any state."""

from __future__ import annotations

import numpy as np
import pytest
from tests.supervisors.test_scripted import _odd_states

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import benchmark_states
from lfd_study.sim.rollout import rollout
from lfd_study.supervisors import ScriptedSupervisor
from lfd_study.supervisors.committed import CommittedSupervisor


@pytest.fixture(scope="module")
def config() -> WorldConfig:
    return WorldConfig()


def test_succeeds_on_most_benchmark_states_without_retreating(config: WorldConfig) -> None:
    supervisor = CommittedSupervisor(config)
    results = [rollout(supervisor, config, s) for s in benchmark_states(config)[:20]]
    assert np.mean([r.success for r in results]) >= 0.85
    controls = np.array([u for r in results for u in r.controls])
    assert controls[:, 1].min() >= 0.0, "never retracts the arm"
    assert np.abs(controls).max() <= 1.0


def test_labels_odd_states_forward_where_the_planner_retreats(config: WorldConfig) -> None:
    committed, planner = CommittedSupervisor(config), ScriptedSupervisor(config)
    odd = _odd_states(config)
    labels = np.array([committed.select_action(s) for s in odd])
    assert np.isfinite(labels).all()
    assert np.abs(labels).max() <= 1.0
    assert labels[:, 1].min() >= 0.0
    assert np.abs(labels).max(axis=1).min() > 0.0, "never parks the arm before success"
    planned = np.array([planner.select_action(s) for s in odd])
    assert (planned[:, 1] < 0).any(), "these are states the planner backs off from"
    again = CommittedSupervisor(config).select_actions(odd)
    assert np.array_equal(labels, again), "state feedback: no memory between calls"


def test_may_retract_straight_when_past_its_push(config: WorldConfig) -> None:
    retracting = CommittedSupervisor(config, may_retract=True)
    labels = np.array([retracting.select_action(s) for s in _odd_states(config)])
    assert np.isfinite(labels).all()
    assert np.abs(labels).max() <= 1.0
    assert (labels[:, 1] < 0).any(), "from beyond the pile it comes back"
