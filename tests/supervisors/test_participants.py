"""The calibratable synthetic participants: zero-mean per-axis noise, the timing terms, the
null participant, and the parameter file round trip."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.geometry import world_vertices
from lfd_study.sim.initial_states import training_state
from lfd_study.supervisors.participants import (
    ParticipantParams,
    RelabelModel,
    RelabelParams,
    TeleopModel,
    TeleopParams,
    near_contact,
)

INTENT = np.array([0.3, -0.2])  # inside the box: the clip does not touch it at these SDs


def test_teleop_noise_is_zero_mean_per_axis_and_delayed() -> None:
    model = TeleopModel(TeleopParams(0.05, 0.12, delay_steps=3), np.random.default_rng(0))
    model.reset()
    first = [model.act(INTENT) for _ in range(3)]
    # Before the first reaction the stick is at rest (noise only).
    assert np.abs(np.mean(first, axis=0)).max() < 0.2
    samples = np.array([model.act(INTENT) for _ in range(20_000)])
    assert samples.mean(axis=0) == pytest.approx(INTENT, abs=0.004)
    assert samples.std(axis=0) == pytest.approx([0.05, 0.12], rel=0.03)
    model.reset()
    ramp = [np.array([0.1 * k, 0.0]) for k in range(6)]
    quiet = TeleopModel(TeleopParams(0.0, 0.0, delay_steps=2), np.random.default_rng(0))
    quiet.reset()
    out = [quiet.act(u)[0] for u in ramp]
    assert out == pytest.approx([0.0, 0.0, 0.0, 0.1, 0.2, 0.3])


def test_relabel_noise_is_zero_mean_lagged_and_larger_near_contact() -> None:
    config = WorldConfig()
    state = training_state(config, 0, 0)
    near = near_contact(state, config)
    params = RelabelParams(0.1, 0.2, contact_gain=2.0, lag_steps=0, missing_p=0.0)
    model = RelabelModel(params, config, np.random.default_rng(1))
    labels = np.array(model.label([state] * 20_000, [INTENT] * 20_000))
    assert labels.mean(axis=0) == pytest.approx(INTENT, abs=0.006)
    scale = 1.0 + 2.0 * near
    assert labels.std(axis=0) == pytest.approx([0.1 * scale, 0.2 * scale], rel=0.03)
    lagged = RelabelModel(
        RelabelParams(0.0, 0.0, contact_gain=0.0, lag_steps=2), config, np.random.default_rng(1)
    )
    ramp = [np.array([0.1 * k, 0.0]) for k in range(5)]
    out = lagged.label([state] * 5, ramp)
    assert [u[0] for u in out if u is not None] == pytest.approx([0.0, 0.0, 0.0, 0.1, 0.2])


def test_near_contact_is_one_at_an_object_and_small_far_away() -> None:
    config = WorldConfig()
    state = training_state(config, 0, 0)
    corner = world_vertices(state.objects[0])[0]
    tip = (float(corner[0]), float(corner[1]))
    touching = replace(state, robot=replace(state.robot, gripper_position=tip))
    assert near_contact(touching, config) == pytest.approx(1.0)
    assert near_contact(state, config) < 0.5


def test_missing_labels_at_the_stated_rate() -> None:
    config = WorldConfig()
    state = training_state(config, 0, 0)
    model = RelabelModel(RelabelParams(missing_p=0.2), config, np.random.default_rng(2))
    labels = model.label([state] * 5000, [INTENT] * 5000)
    assert sum(u is None for u in labels) / 5000 == pytest.approx(0.2, abs=0.02)


def test_draw_spreads_participants_and_null_copies_the_teleop_noise() -> None:
    population = ParticipantParams(spread=0.3)
    people = [population.draw(np.random.default_rng(i)) for i in range(400)]
    ratios = np.log([p.relabel.extension_sd / population.relabel.extension_sd for p in people])
    assert float(np.median(ratios)) == pytest.approx(0.0, abs=0.05)
    assert float(np.std(ratios)) == pytest.approx(0.3, rel=0.1)
    null = people[0].with_teleop_labels()
    assert null.relabel.sd == pytest.approx(null.teleop.sd)
    assert null.relabel.lag_steps == null.teleop.delay_steps
    assert null.relabel.contact_gain == 0.0
    assert null.teleop == people[0].teleop


def test_params_round_trip_through_json() -> None:
    params = ParticipantParams(TeleopParams(0.2, 0.3, 1), RelabelParams(0.4, 0.9, 0.5, 3, 0.1))
    assert ParticipantParams.from_json(params.to_json()) == params
    with pytest.raises(ValueError, match="missing_p"):
        RelabelParams(missing_p=1.0)
    with pytest.raises(ValueError, match="delay_steps"):
        TeleopParams(delay_steps=-1)
