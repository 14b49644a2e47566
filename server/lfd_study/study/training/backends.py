"""What training and evaluation jobs, and RC rollouts, need from a learner.

The worker talks to a :class:`LearningBackend`; :mod:`lfd_study.study.training.torch_backend` wires
the project's CNN (``lfd_study.learning``). :class:`FeatureRidgeBackend` is a real but tiny
learner — ridge regression on hand-made scene features — that trains in milliseconds; the
store's tests and quick simulations use it so that they exercise the whole pipeline without
spending minutes in torch.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from lfd_study.sim.rollout import Control, Policy, StatewisePolicy, rollout
from lfd_study.sim.state import SceneState
from lfd_study.study.protocol_settings import Settings
from lfd_study.study.sim_setup import world_config


@dataclass(frozen=True)
class DemoTrajectory:
    """One demonstration as training data: states (SceneState JSON) and their controls."""

    trajectory_id: int
    kind: str
    states: list[str]
    controls: list[tuple[float, float]]


@dataclass(frozen=True)
class TrainProgress:
    epoch: int
    max_epochs: int
    train_loss: float | None
    validation_loss: float | None


@dataclass(frozen=True)
class TrainOutcome:
    model: Any
    metrics: dict[str, Any]


@dataclass(frozen=True)
class EpisodeResult:
    success: bool
    steps: int


class LearningBackend(Protocol):
    """Train, save, evaluate and run policies. Implementations must be deterministic in seed."""

    name: str
    code_version: str

    def train(
        self,
        demos: Sequence[DemoTrajectory],
        *,
        preset: str,
        seed: int,
        settings: Settings,
        progress: Callable[[TrainProgress], None],
    ) -> TrainOutcome: ...

    def save(self, model: Any, path: Path) -> None:
        """Write the model to `path` (the caller makes the write atomic)."""
        ...

    def evaluate(
        self, weights: Path, *, preset: str, states: Sequence[str], settings: Settings
    ) -> list[EpisodeResult]: ...

    def policy(self, weights: Path, *, preset: str, settings: Settings) -> Policy:
        """The saved policy behind the rollout loop's face (what RC rollouts run)."""
        ...


def scene_features(state: SceneState) -> NDArray[np.float64]:
    """Gripper pose and each object's offset from the gripper, objects sorted by distance."""
    robot = state.robot
    gx, gy = robot.gripper_position
    centres = []
    for obj in state.objects:
        centre = np.asarray(obj.position, dtype=np.float64)
        centres.append(centre - (gx, gy))
    centres.sort(key=lambda c: float(np.hypot(*c)))
    feats = [1.0, robot.rotation, robot.extension / 50.0, gx / 100.0, gy / 100.0]
    for c in centres:
        feats.extend([c[0] / 50.0, c[1] / 50.0])
    mean = np.mean(centres, axis=0)
    feats.extend([mean[0] / 50.0, mean[1] / 50.0])
    return np.asarray(feats, dtype=np.float64)


class FeatureRidgeBackend:
    """Ridge regression from :func:`scene_features` to normalised controls."""

    name = "feature_ridge"
    code_version = "feature_ridge-1"

    def __init__(self, alpha: float = 1e-2) -> None:
        self.alpha = alpha

    def train(
        self,
        demos: Sequence[DemoTrajectory],
        *,
        preset: str,
        seed: int,
        settings: Settings,
        progress: Callable[[TrainProgress], None],
    ) -> TrainOutcome:
        x = np.array([scene_features(SceneState.from_json(s)) for d in demos for s in d.states])
        y = np.array([c for d in demos for c in d.controls], dtype=np.float64)
        if len(x) == 0:
            raise ValueError("cannot train on an empty dataset")
        progress(TrainProgress(0, 1, None, None))
        a = x.T @ x + self.alpha * np.eye(x.shape[1])
        w = np.linalg.solve(a, x.T @ y)
        loss = float(np.mean((np.clip(x @ w, -1, 1) - y) ** 2))
        progress(TrainProgress(1, 1, loss, None))
        return TrainOutcome(w, {"train_loss": loss, "pairs": len(x), "trajectories": len(demos)})

    def save(self, model: Any, path: Path) -> None:
        buffer = io.BytesIO()
        np.save(buffer, np.asarray(model), allow_pickle=False)
        path.write_bytes(buffer.getvalue())

    def _load(self, weights: Path) -> NDArray[np.float64]:
        return np.load(io.BytesIO(weights.read_bytes()), allow_pickle=False)  # type: ignore[no-any-return]

    def policy(self, weights: Path, *, preset: str, settings: Settings) -> Policy:
        return FeatureRidgePolicy(self._load(weights))

    def evaluate(
        self, weights: Path, *, preset: str, states: Sequence[str], settings: Settings
    ) -> list[EpisodeResult]:
        policy = self.policy(weights, preset=preset, settings=settings)
        config = world_config(settings)
        out = []
        for state in states:
            result = rollout(policy, config, SceneState.from_json(state))
            out.append(EpisodeResult(result.success, result.steps))
        return out


class FeatureRidgePolicy(StatewisePolicy):
    """The ridge weights applied to one state's features, clipped to [-1, 1]²."""

    def __init__(self, weights: NDArray[np.float64]) -> None:
        self.weights = weights

    def select_action(self, state: SceneState) -> Control:
        return np.clip(scene_features(state) @ self.weights, -1.0, 1.0)
