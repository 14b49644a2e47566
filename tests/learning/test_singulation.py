"""The learners on the real singulation world: demonstrations, rollouts, labels, policies."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch

from lfd_study.learning.baselines import held_out_baselines
from lfd_study.learning.dataset import Dataset
from lfd_study.learning.evaluation import evaluate, evaluate_policy, surrogate_loss_physical
from lfd_study.learning.loops import Aggregate, learn_dagger, learn_hc
from lfd_study.learning.network import Net6, init_net6
from lfd_study.learning.observations import StatePolicy
from lfd_study.learning.policies import CnnPolicy, PolicyMetadata
from lfd_study.learning.presets import FAST, CnnConfig
from lfd_study.learning.singulation import (
    CnnFitter,
    LinearFitter,
    PolicyRoller,
    SupervisorDemonstrator,
    SupervisorLabeller,
    TrainingStateStream,
)
from lfd_study.sim import SingulationWorld, held_out_states
from lfd_study.sim.config import ControlBounds
from lfd_study.sim.rollout import Control, StatewisePolicy
from lfd_study.sim.state import SceneState
from lfd_study.supervisors import RetroactiveLabelNoise, ScriptedSupervisor

QUICK = CnnConfig(name="quick", resolution=32, max_epochs=2, input_scale=8.0)


def _random_cnn(seed: int, resolution: int = 32) -> CnnPolicy:
    """A CNN with large random weights: varied, state-dependent controls."""
    config = CnnConfig(name=f"random{resolution}", resolution=resolution, input_scale=8.0)
    net = Net6(config)
    init_net6(net, config, torch.Generator().manual_seed(seed))
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(30.0)
        net.out.bias.copy_(torch.tensor([0.0, 0.8]))
    return CnnPolicy(net, config, PolicyMetadata(config.to_dict(), None, 0, 0, seed))


def test_demonstrations_replay_exactly_and_stop_at_success(
    world_config: Any, supervisor_demos: list[Any]
) -> None:
    demo = supervisor_demos[0]
    assert demo.driver == "supervisor"
    world = SingulationWorld(world_config)
    world.reset_to(demo.states[0])
    for t, control in enumerate(demo.controls):
        assert world.state() == demo.states[t]
        assert not world.is_success()
        world.step(control)
    assert world.is_success(), "a demonstration ends at the first singulated state"
    lengths = [len(d.states) for d in supervisor_demos]
    assert max(lengths) <= world_config.horizon
    assert np.mean([len(d.states) < world_config.horizon for d in supervisor_demos]) > 0.9


def test_labeller_drops_missing_labels_and_matches_the_supervisor(
    world_config: Any, supervisor_demos: list[Any]
) -> None:
    supervisor = ScriptedSupervisor(world_config)
    states = [list(supervisor_demos[1].states[:5]), list(supervisor_demos[2].states[:3])]
    clean = SupervisorLabeller(supervisor).label(states)
    for got, want in zip(clean[0], supervisor.select_actions(states[0]), strict=True):
        assert got is not None
        assert np.array_equal(got, want)
    silent = RetroactiveLabelNoise(0.0, 1.0, 1.0, np.random.default_rng(0))
    labels = SupervisorLabeller(supervisor, silent).label(states)
    assert [len(x) for x in labels] == [5, 3]
    assert all(u is None for x in labels for u in x)
    fitter = CnnFitter(world_config, QUICK)
    data = Aggregate(list(supervisor_demos[:1]))
    before = len(fitter.dataset(data))
    from lfd_study.learning.loops import LabelledTrajectory

    data.add(LabelledTrajectory(tuple(states[0]), tuple(labels[0]), "robot"))
    after = fitter.dataset(data)
    assert len(after) == before
    assert after.n_trajectories == 2


def test_batched_evaluation_equals_one_by_one(
    world_config: Any, fast_policy_60: StatePolicy
) -> None:
    # The trained policy: on the held-out states random CNNs singulate nothing, and the lockstep
    # bookkeeping needs rollouts that end at different steps, some early by success.
    policy = fast_policy_60
    states = held_out_states(world_config)
    batched = evaluate(policy, world_config, states, batched=True)
    single = evaluate(policy, world_config, states, batched=False)
    assert batched == single
    steps = {r.steps for r in batched.results}
    assert len(steps) > 1, "rollouts of different lengths exercise the lockstep bookkeeping"
    assert 0 < batched.n_successes < batched.n_states


def test_cnn_predict_is_batch_invariant() -> None:
    policy = _random_cnn(5, resolution=64)
    obs = (np.random.default_rng(0).random((30, 64, 64)) < 0.2).astype(np.uint8)
    batch = policy.predict(obs)
    for i in range(30):
        assert np.array_equal(policy.predict(obs[i : i + 1])[0], batch[i])
    assert np.array_equal(policy.predict(obs[:7]), batch[:7])


def test_surrogate_loss_in_physical_units() -> None:
    config = CnnConfig(name="zero32", resolution=32, input_scale=8.0)
    net = Net6(config)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
    zero = CnnPolicy(net, config, PolicyMetadata(config.to_dict(), None, 0, 0, 0))
    controls = np.array([[0.5, -0.2], [-1.0, 0.6]], np.float32)
    data = Dataset(np.zeros((2, 32, 32), np.uint8), controls, np.array([0, 1]), 2)
    loss = surrogate_loss_physical(zero, data, ControlBounds(rotation_deg=1.5, extension_cm=1.0))
    assert loss.rotation_rad == pytest.approx(0.75 * math.radians(1.5))
    assert loss.translation_mm == pytest.approx(0.4 * 10.0)


class _Constant(StatewisePolicy):
    """The trivial bar: one control whatever the state."""

    def __init__(self, control: Control) -> None:
        self.control = np.asarray(control, dtype=np.float64)

    def select_action(self, state: SceneState) -> Control:
        return self.control


class _Uniform(StatewisePolicy):
    """The random bar: a uniform control in the box at every step."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def select_action(self, state: SceneState) -> Control:
        return self.rng.uniform(-1, 1, 2)


def test_fast_policy_from_60_demos_singulates(
    world_config: Any, supervisor_demos: list[Any], fast_policy_60: StatePolicy
) -> None:
    """The acceptance bar: ≥ 35 % of the 30 held-out states, far above trivial policies
    (on states v5 the best of 121 constant controls singulates 10 %)."""
    assert fast_policy_60.policy.config == FAST
    learned = evaluate_policy(fast_policy_60.policy, world_config)
    states = held_out_states(world_config)
    rng = np.random.default_rng(0)
    random = evaluate(_Uniform(rng), world_config, states)
    still = evaluate(_Constant(np.zeros(2)), world_config, states)
    mean_control = np.mean(np.concatenate([np.array(d.controls) for d in supervisor_demos]), 0)
    # Constant policies: the supervisor's mean control and a grid of pushes (straight,
    # and swept to either side, at full and half speed); the best of them is the bar.
    constants = [mean_control] + [
        np.array([rotation, extension])
        for rotation in (-0.6, -0.3, 0.0, 0.3, 0.6)
        for extension in (1.0, 0.5)
    ]
    best_constant = max(
        evaluate(_Constant(u), world_config, states).success_rate for u in constants
    )
    print(
        f"learned {learned.success_rate:.2f} random {random.success_rate:.2f} "
        f"zero {still.success_rate:.2f} best constant {best_constant:.2f}"
    )
    assert learned.success_rate >= 0.35
    assert learned.success_rate >= random.success_rate + 0.3
    assert learned.success_rate >= still.success_rate + 0.3
    # Measured on states v5: learned 0.43, best constant of this grid 0.10 (on v2, the
    # default before: learned 0.87, best constant 0.50).
    assert learned.success_rate >= best_constant + 0.25
    fine_grid = held_out_baselines(world_config).best_constant.success_rate
    assert learned.success_rate >= fine_grid + 0.25

    # It learned the state-dependent part of the supervisor, not just its mean control.
    fitter = CnnFitter(world_config, FAST)
    held = TrainingStateStream(world_config, 99)
    demos = SupervisorDemonstrator(world_config, ScriptedSupervisor(world_config), held)
    test = fitter.dataset(Aggregate(demos.demonstrate(8, rng)))
    train = fitter.dataset(Aggregate(list(supervisor_demos)))
    mean = train.controls.mean(axis=0)
    constant_error = np.abs(test.controls - mean).mean(axis=0)
    policy_error = np.abs(fast_policy_60.policy.predict(test.observations) - test.controls)
    # Mean absolute error per output, over 8 demonstrations from an unseen stream: the
    # supervisor's choice of which object to push is hard to read off 32 px, so the
    # margin is modest (measured: 0.86 and 0.83 of the constant's error).
    assert (policy_error.mean(axis=0) < 0.9 * constant_error).all()


def test_hc_and_dagger_loops_on_singulation(world_config: Any, supervisor_demos: list[Any]) -> None:
    supervisor = ScriptedSupervisor(world_config)
    rng = np.random.default_rng(0)

    class Replay:
        """Hands out the cached demonstrations (generation is covered elsewhere)."""

        def __init__(self) -> None:
            self.used = 0

        def demonstrate(self, count: int, rng: np.random.Generator) -> list[Any]:
            out = supervisor_demos[self.used : self.used + count]
            self.used += count
            return list(out)

    hc = learn_hc(Replay(), LinearFitter(world_config), [2, 4], rng)
    assert [c.n_demos for c in hc] == [2, 4]
    assert hc[1].n_pairs == sum(len(d.states) for d in supervisor_demos[:4])

    roller = PolicyRoller(world_config, TrainingStateStream(world_config, 0, start=2))
    checkpoints = learn_dagger(
        Replay(),
        roller,
        SupervisorLabeller(supervisor),
        CnnFitter(world_config, QUICK),
        initial_demos=2,
        iterations=1,
        rollouts_per_iteration=2,
        rng=rng,
        retrain="finetune",
    )
    assert [c.n_demos for c in checkpoints] == [2, 4]
    added = checkpoints[1].n_pairs - checkpoints[0].n_pairs
    assert 2 <= added <= 2 * world_config.horizon
    assert roller.states.next_index == 4


def test_dagger_with_beta_one_rolls_out_the_supervisor(world_config: Any) -> None:
    """β = 1 executes the expert everywhere: RC's rollouts are then HC's demonstrations."""
    supervisor = ScriptedSupervisor(world_config)
    demos = SupervisorDemonstrator(
        world_config, supervisor, TrainingStateStream(world_config, 5, start=1)
    ).demonstrate(2, np.random.default_rng(0))
    roller = PolicyRoller(world_config, TrainingStateStream(world_config, 5, start=1))
    visited: list[list[Any]] = []

    class Recorder(SupervisorLabeller):
        def label(self, rollouts: Any) -> list[list[Any]]:
            visited.extend(list(r) for r in rollouts)
            return super().label(rollouts)

    first = SupervisorDemonstrator(world_config, supervisor, TrainingStateStream(world_config, 5))
    checkpoints = learn_dagger(
        first,
        roller,
        Recorder(supervisor),
        LinearFitter(world_config),
        initial_demos=1,
        iterations=1,
        rollouts_per_iteration=2,
        rng=np.random.default_rng(0),
        beta=1.0,
        expert=supervisor,
    )
    assert [list(d.states) for d in demos] == visited
    assert checkpoints[1].n_pairs - checkpoints[0].n_pairs == sum(len(d.states) for d in demos)


def test_learn_curve_command_writes_csv_png_json(tmp_path: Any) -> None:
    import json

    from typer.testing import CliRunner

    from lfd_study.cli.main import app

    out = tmp_path / "curves"
    result = CliRunner().invoke(
        app,
        [
            "learn-curve",
            "--supervisors",
            "2",
            "--initial-demos",
            "2",
            "--iterations",
            "1",
            "--rollouts",
            "1",
            "--preset",
            "linear",
            "--out",
            str(out),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    curves = {(c["algorithm"], c["n_demos"]): c for c in summary["curves"]}
    assert set(curves) == {("hc", 2), ("hc", 3), ("rc", 2), ("rc", 3)}
    assert all(c["n_supervisors"] == 2 for c in curves.values())
    # HC and RC share the first policy, so their first points agree exactly.
    assert curves["hc", 2]["success_mean"] == curves["rc", 2]["success_mean"]
    rows = (out / "curves.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 2 * 4
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The figure and the summary carry the state set's baselines on the same states.
    bars = held_out_baselines().summary()
    assert summary["baselines"] == bars | {
        "best_constant_control": list(bars["best_constant_control"])
    }
    assert json.loads((out / "summary.json").read_text())["baselines"] == summary["baselines"]
