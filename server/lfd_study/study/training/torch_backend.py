"""The project's learner (``lfd_study.learning``: the paper's CNN) behind LearningBackend.

Training runs with one torch thread: on this project's 2-core machines a worker must never
starve the live teleoperation sessions. A preset that selects its epoch on a selection set
(`CnnConfig.selection = "best"`) cannot be trained here: a participant's data are all the
policy's own, and selecting on them is the artefact the `fast` preset's notes describe.
Policies are checked on load against the preset and the world config they will be used
with (control bounds, rate), so a policy can never be rolled out under settings it was
not trained for.
"""

from __future__ import annotations

import functools
import subprocess
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

import lfd_study
from lfd_study.learning.dataset import Dataset
from lfd_study.learning.evaluation import evaluate_policy, surrogate_loss_physical
from lfd_study.learning.observations import StatePolicy, dataset_from_states
from lfd_study.learning.policies import CnnPolicy, LinearPolicy, jsonable, load_policy
from lfd_study.learning.presets import PolicyConfig, get_preset
from lfd_study.learning.reference import ReferenceDemos
from lfd_study.learning.training import TrainingProgress, splits, train_policy
from lfd_study.sim.config import ControlBounds, WorldConfig
from lfd_study.sim.state import SceneState
from lfd_study.study.protocol_settings import Settings
from lfd_study.study.sim_setup import world_config
from lfd_study.study.training.backends import (
    DemoTrajectory,
    EpisodeResult,
    TrainOutcome,
    TrainProgress,
)
from lfd_study.supervisors import ScriptedSupervisor

#: `Policy.training_metrics` key of Table I's surrogate loss: the policy's test split (10
#: of 60 trajectories, never trained, validated or selected on), read by `lfd_study.analysis`.
HOLDOUT_SURROGATE_KEY = "holdout_surrogate"
#: Key of the loss on a common test set: the scripted supervisor's demonstrations from
#: reserved states (`learning.reference`), the same pairs for every policy of a world. An
#: HC policy's test split is demonstrations and an RC policy's mostly robot rollouts, so
#: Table I's figure compares unlike sets; this one does not.
REFERENCE_SURROGATE_KEY = "reference_surrogate"


def _holdout_surrogate(
    policy: CnnPolicy | LinearPolicy,
    dataset: Dataset,
    preset: PolicyConfig,
    seed: int,
    bounds: ControlBounds,
) -> dict[str, float | int] | None:
    """Table I's surrogate loss (mm, rad) on the trajectories held out from training."""
    test = splits(dataset, preset, seed).test
    if test is None or len(test) == 0:
        return None
    return surrogate_loss_physical(policy, test, bounds).to_dict()


@functools.lru_cache(maxsize=4)
def _reference_demos(config: WorldConfig) -> ReferenceDemos:
    """Made once per world config and process (10 demonstrations, a few seconds)."""
    return ReferenceDemos.make(config, ScriptedSupervisor(config))


@functools.cache
def code_version() -> str:
    """Package version plus the git commit when run from a checkout."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
            check=False,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"lfd_study {lfd_study.__version__}" + (f"+{commit}" if commit else "")


class TorchBackend:
    """`device` trains and evaluates (a GPU worker's CUDA); the policies served to RC
    rollouts (`policy`) always run on the CPU of the web server that loads them."""

    name = "torch"

    def __init__(self, threads: int = 1, device: torch.device | None = None) -> None:
        self.threads = threads
        self.device = device or torch.device("cpu")
        # Inference too runs on `threads` intra-op threads (torch's default is one per core):
        # a web server steps the robot's policy for many sessions at once, one small forward
        # each, and a second intra-op thread only waits for a core the event loop needs.
        torch.set_num_threads(threads)
        self.code_version = code_version()

    def train(
        self,
        demos: Sequence[DemoTrajectory],
        *,
        preset: str,
        seed: int,
        settings: Settings,
        progress: Callable[[TrainProgress], None],
    ) -> TrainOutcome:
        config = world_config(settings)
        policy_config = get_preset(preset)
        data = [
            (
                [SceneState.from_json(s) for s in d.states],
                [np.asarray(c, dtype=np.float64) for c in d.controls],
            )
            for d in demos
        ]
        dataset = dataset_from_states(data, config, policy_config.resolution)

        def report(p: TrainingProgress) -> None:
            progress(TrainProgress(p.epoch, p.max_epochs, p.train_loss, p.validation_loss))

        policy = train_policy(
            dataset,
            policy_config,
            seed=seed,
            progress=report,
            threads=self.threads,
            device=self.device,
        )
        if isinstance(policy, CnnPolicy) and policy.device.type != "cpu":
            # The metrics below and the saved weights come from the CPU copy.
            policy = CnnPolicy(policy.net.cpu(), policy.config, policy.metadata)
        metrics: dict[str, Any] = jsonable(policy.metadata.to_dict())
        metrics[HOLDOUT_SURROGATE_KEY] = _holdout_surrogate(
            policy, dataset, policy_config, seed, config.bounds
        )
        state_policy = StatePolicy(policy, config)
        reference = _reference_demos(config).loss(state_policy, config)
        metrics[REFERENCE_SURROGATE_KEY] = reference.to_dict()
        return TrainOutcome(policy, metrics)

    def save(self, model: Any, path: Path) -> None:
        if not isinstance(model, CnnPolicy | LinearPolicy):
            raise TypeError(f"cannot save a {type(model).__name__}")
        model.save(path)

    def _load(
        self, weights: Path, preset: str, settings: Settings, device: torch.device | None = None
    ) -> CnnPolicy | LinearPolicy:
        config = world_config(settings)
        return load_policy(
            weights,
            expected_config=get_preset(preset),
            expected_world=config.to_dict(),
            device=device,
        )

    def evaluate(
        self, weights: Path, *, preset: str, states: Sequence[str], settings: Settings
    ) -> list[EpisodeResult]:
        policy = self._load(weights, preset, settings, self.device)
        result = evaluate_policy(
            policy, world_config(settings), [SceneState.from_json(s) for s in states]
        )
        return [EpisodeResult(r.success, r.steps) for r in result.results]

    def policy(self, weights: Path, *, preset: str, settings: Settings) -> StatePolicy:
        """A policy to drive live rollouts with, warmed (see `CnnPolicy.warm`)."""
        policy = self._load(weights, preset, settings)
        if isinstance(policy, CnnPolicy):
            policy.warm()
        return StatePolicy(policy, world_config(settings))
