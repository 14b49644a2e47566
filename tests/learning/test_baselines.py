"""The baselines of a state set: supervisor, best constant of a fine grid, random."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lfd_study.learning import baselines as bl
from lfd_study.sim.config import WorldConfig
from lfd_study.sim.initial_states import STATE_SET_VERSION, held_out_states
from lfd_study.sim.rollout import rollout

V2, V3, V4 = "singulation-states-v2", "singulation-states-v3", "singulation-states-v4"
V5 = "singulation-states-v5"


def test_the_contact_shortcut_agrees_with_full_physics() -> None:
    """A constant whose path never nears an object fails; any other one is simulated."""
    config = WorldConfig()
    states = held_out_states(config, version=V3)
    skipped = 0
    for control in ([1.0, 0.0], [-1.0, 0.4], [0.0, 1.0], [0.4, -0.6], [-0.2, 0.8], [0.6, 0.6]):
        u = np.array(control)
        for state in states:
            if not bl.may_touch(config, state, u):
                skipped += 1
                assert not rollout(bl.ConstantPolicy(u), config, state).success
    assert skipped > 60, "the shortcut must actually skip rollouts for this test to mean much"


def test_constant_path_follows_the_clamped_joints() -> None:
    config = WorldConfig()
    state = held_out_states(config)[0]
    path = bl.constant_path(config, state, np.array([1.0, 1.0]))
    assert path.shape == (1 + config.horizon * 4, 2)
    assert np.allclose(path[0], state.robot.gripper_position)
    reach = np.hypot(*(path - np.asarray(config.base_position_cm)).T)
    assert reach.max() <= config.extension_limits_cm[1] + 1e-9


def test_baselines_are_cached_by_fingerprint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = WorldConfig(horizon=5)  # not the packaged world: computed, then cached
    first = bl.held_out_baselines(config, cache_dir=tmp_path)
    assert first.states == "held-out"
    assert first.supervisor.states == 30
    assert len(first.constants) == len(bl.GRID_ROTATION) * len(bl.GRID_EXTENSION)
    assert first.best_constant.successes == max(c.successes for c in first.constants)
    (stored,) = tmp_path.iterdir()
    assert json.loads(stored.read_text())["fingerprint"] == first.fingerprint

    def refuse(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("a cached figure was recomputed")

    monkeypatch.setattr(bl, "compute_baselines", refuse)
    assert bl.held_out_baselines(config, cache_dir=tmp_path) == first
    other = replace(config, horizon=6)
    assert bl.fingerprint(other, STATE_SET_VERSION, "held-out") != first.fingerprint
    assert bl.fingerprint(config, V3, "held-out") != first.fingerprint
    with pytest.raises(AssertionError, match="recomputed"):
        bl.held_out_baselines(other, cache_dir=tmp_path)


def test_sim_baselines_command_prints_baselines_and_spread() -> None:
    from typer.testing import CliRunner

    from lfd_study.cli.main import app

    result = CliRunner().invoke(app, ["sim", "--baselines", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["state_set_version"] == STATE_SET_VERSION
    packaged = bl.held_out_baselines().summary()
    assert report["held_out"]["supervisor"] == packaged["supervisor"]
    assert report["held_out"]["best_constant"] == packaged["best_constant"]
    assert report["held_out"]["random"] == packaged["random"]
    spread = report["held_out_spread"]
    assert spread["states"] == 30
    assert spread["configured"]["version"] == STATE_SET_VERSION
    bad = CliRunner().invoke(app, ["sim", "--baselines", "--state-set", "singulation-states-v0"])
    assert bad.exit_code != 0
    assert "unknown initial-state set" in bad.output


@pytest.mark.parametrize("version", [V4, V5])
def test_meets_issue_11s_targets_as_shipped(version: str) -> None:
    """The shipped v4 and v5 figures are for today's default world and state-set spec
    (their fingerprint) and hold issue 11's bars: supervisor ≥ 0.95, best of the 121
    constant controls ≤ 0.15, random ≤ 0.05 on the 30 held-out states. That they are what
    a fresh computation gives is the slow test below."""
    shipped = bl.cached_baselines(WorldConfig(), version=version, cache_dir=Path("/nonexistent"))
    assert shipped is not None, f"the packaged {version} baselines no longer match the world"
    assert shipped.supervisor.success_rate >= 0.95
    assert shipped.best_constant.success_rate <= 0.15
    assert shipped.random.success_rate <= 0.05
    assert len(shipped.constants) == 121


@pytest.mark.slow
@pytest.mark.parametrize("version", [V4, V5])
def test_discriminates_as_packaged(tmp_path: Path, version: str) -> None:
    """v4's and v5's baselines computed afresh equal the shipped copy (and so hold the
    bars)."""
    config = WorldConfig()
    fresh = bl.held_out_baselines(config, version=version, cache_dir=tmp_path, recompute=True)
    print(fresh.summary())
    assert fresh.best_constant.success_rate <= 0.15
    assert bl.Baselines.from_dict(json.loads(bl.packaged_path(version).read_text())) == fresh


@pytest.mark.slow
def test_v3_discriminates_as_packaged(tmp_path: Path) -> None:
    """v3's baselines on its 30 held-out states, computed afresh (not read back).

    Issue 11 asks for supervisor ≥ 0.95, best constant ≤ 0.15 and random ≤ 0.05. v3 meets
    the first and the last; its best constant (of 121) measures 0.20, which is what this
    holds it to (DEVELOPERS.md, "Known gaps", says why 0.15 is out of reach by placing
    piles alone). The copy shipped with the package must be what this computes.
    """
    config = WorldConfig()
    fresh = bl.held_out_baselines(config, version=V3, cache_dir=tmp_path, recompute=True)
    print(fresh.summary())
    assert fresh.supervisor.success_rate >= 0.95
    assert fresh.best_constant.success_rate <= 0.2
    assert fresh.random.success_rate <= 0.05
    assert bl.Baselines.from_dict(json.loads(bl.packaged_path(V3).read_text())) == fresh


@pytest.mark.slow
def test_v2_baselines_as_packaged(tmp_path: Path) -> None:
    """The current default's shipped baselines are what a fresh computation gives; a
    constant control does far better on it than on v3."""
    config = WorldConfig()
    fresh = bl.held_out_baselines(config, version=V2, cache_dir=tmp_path, recompute=True)
    print(fresh.summary())
    assert bl.Baselines.from_dict(json.loads(bl.packaged_path(V2).read_text())) == fresh
    v3 = bl.held_out_baselines(config, version=V3)
    assert fresh.best_constant.success_rate >= v3.best_constant.success_rate + 0.2
