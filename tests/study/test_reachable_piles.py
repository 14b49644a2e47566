"""Reachability of a pile within an episode's horizon, and the study's resampling of the
piles it hands out (the pilot's practice pile lay 68.8 cm from the base with 65 cm of
reach in 40 steps)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from api.live import REPO_ROOT
from lfd_study.db import unit_of_work
from lfd_study.db.models import Study
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.reach import is_reachable, pile_gap_cm
from lfd_study.sim.state import ObjectState, SceneState
from lfd_study.sim.world import home_robot_state
from lfd_study.study.enrolment import create_study
from lfd_study.study.errors import InvalidInput
from lfd_study.study.kernel.streams import (
    REACH_SAMPLE,
    RESAMPLE_STRIDE,
    check_protocol_reach,
    reachable_state_json,
)
from lfd_study.study.protocol import load_protocol, parse_protocol
from lfd_study.study.sim_setup import initial_state_json, world_config

SQUARE = ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))


def pilot_config() -> WorldConfig:
    proto, _ = load_protocol(Path(REPO_ROOT / "study_protocols" / "pilot.yaml"))
    return world_config(proto.settings)


def one_square(config: WorldConfig, x: float, y: float, angle: float = 0.0) -> SceneState:
    return SceneState(
        step=0,
        robot=home_robot_state(config),
        objects=(ObjectState(vertices=SQUARE, position=(x, y), angle=angle),),
    )


def test_gap_straight_ahead_is_distance_minus_reach_minus_gripper() -> None:
    config = pilot_config()  # home extension 25 cm, 1 cm per step, 40 steps: 65 cm
    bx, by = config.base_position_cm
    reach = config.home_extension_cm + config.horizon * config.bounds.extension_cm
    near_edge = reach + 4.0  # the square's near edge, 4 cm beyond the reach
    state = one_square(config, bx, by + near_edge + 1.0)
    gap = pile_gap_cm(config, state, config.horizon)
    assert gap == pytest.approx(4.0 - config.gripper_radius_cm, abs=0.01)
    assert not is_reachable(config, state, config.horizon)
    # Five more steps of extension reach it; so does the same pile 4 cm nearer.
    assert is_reachable(config, state, config.horizon + 5)
    assert is_reachable(config, one_square(config, bx, by + reach), config.horizon)


def test_gap_beside_the_rotation_limit_is_to_the_limiting_ray() -> None:
    config = pilot_config()
    bx, by = config.base_position_cm
    limit = config.rotation_limits_rad[1]
    # 40 cm out along the arm's furthest counter-clockwise direction, then 6 cm further
    # round (the square turned square to the ray): the nearest reachable tip is on it.
    along = (bx - 40.0 * math.sin(limit), by + 40.0 * math.cos(limit))
    normal = (-math.cos(limit), -math.sin(limit))
    state = one_square(config, along[0] + 7.0 * normal[0], along[1] + 7.0 * normal[1], limit)
    gap = pile_gap_cm(config, state, 200)
    assert gap == pytest.approx(6.0 - config.gripper_radius_cm, abs=0.05)


def test_a_pile_out_of_reach_is_resampled() -> None:
    """A slot whose pile the gripper cannot reach within the horizon draws again, the
    same way every time. The current set (v5) keeps every pile within 21 steps of its one
    start, so a protocol with a horizon shorter than that is what puts one out of reach."""
    config = replace(pilot_config(), horizon=14)
    seed = 7  # pilot.yaml's study seed; participant 1's stream, practice_hc (phase 3)
    stream = (seed % 100_000) * 10_000 + 1
    index = next(
        i
        for i in range(3000, 3100)
        if not is_reachable(
            config, SceneState.from_json(initial_state_json(config, stream, i)), config.horizon
        )
    )
    state = SceneState.from_json(initial_state_json(config, stream, index))
    assert pile_gap_cm(config, state, config.horizon) > 0.0
    drawn, used = reachable_state_json(config, stream, index)
    assert used % RESAMPLE_STRIDE == index
    assert used > index
    assert is_reachable(config, SceneState.from_json(drawn), config.horizon)
    # Deterministic: the slot draws the same pile again.
    assert reachable_state_json(config, stream, index) == (drawn, used)


def test_a_reachable_pile_is_kept_as_drawn() -> None:
    config = pilot_config()
    stream = 7 * 10_000 + 1
    state = initial_state_json(config, stream, 3001)
    assert is_reachable(config, SceneState.from_json(state), config.horizon)
    assert reachable_state_json(config, stream, 3001) == (state, 3001)


def test_a_horizon_that_reaches_no_pile_is_refused() -> None:
    config = replace(pilot_config(), horizon=1)
    with pytest.raises(InvalidInput, match="no pile within reach in 1 steps"):
        reachable_state_json(config, 7 * 10_000 + 1, 3001)


def test_a_protocol_whose_horizon_reaches_too_few_piles_is_refused_at_upload(
    factory: sessionmaker[Session],
) -> None:
    """Upload-time validation: the pilot's 40 steps reach most sample piles (the rest are
    resampled per slot); 4 steps reach almost none, so the study is refused, nothing
    stored, with the numbers and what to change."""
    text = (REPO_ROOT / "study_protocols" / "pilot.yaml").read_text()
    reachable, _ = check_protocol_reach(pilot_config())
    assert reachable >= REACH_SAMPLE // 2
    short = text.replace("horizon: 40", "horizon: 4")
    protocol = parse_protocol(short, "short.yaml")
    refused = pytest.raises(InvalidInput, match=r"horizon of 4 steps reaches only \d+ of 32")
    with refused, unit_of_work(factory) as s:
        create_study(s, protocol, short)
    with unit_of_work(factory) as s:
        assert s.scalar(select(func.count()).select_from(Study)) == 0
