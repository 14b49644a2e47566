from __future__ import annotations

import math

import numpy as np
import pytest

from lfd_study.sim.config import ControlBounds, WorldConfig


def test_to_physical_clips_then_scales() -> None:
    bounds = ControlBounds(rotation_deg=1.5, extension_cm=1.0)
    out = bounds.to_physical(np.array([3.0, -0.5]))
    assert out == pytest.approx([math.radians(1.5), -0.5])
    assert bounds.to_physical([-7.0, 9.0]) == pytest.approx([-math.radians(1.5), 1.0])


def test_to_normalised_inverts_to_physical() -> None:
    bounds = ControlBounds(rotation_deg=2.0, extension_cm=0.5)
    control = np.array([0.3, -0.8])
    assert bounds.to_normalised(bounds.to_physical(control)) == pytest.approx(control)


def test_non_finite_controls_are_rejected() -> None:
    with pytest.raises(ValueError, match="finite"):
        ControlBounds().to_physical([math.nan, 0.0])


def test_world_config_round_trips_through_dict() -> None:
    config = WorldConfig(horizon=50, bounds=ControlBounds(2.0, 0.5), policy_resolution=32)
    assert WorldConfig.from_dict(config.to_dict()) == config


def test_inconsistent_timing_is_rejected() -> None:
    with pytest.raises(ValueError, match="control period"):
        WorldConfig(physics_dt=0.01, substeps=20, control_hz=10.0)


def test_unknown_fields_are_rejected() -> None:
    with pytest.raises(ValueError, match="unknown"):
        WorldConfig.from_dict({"table_size": 1.0})
