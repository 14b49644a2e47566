"""A learning backend for the worker crash test: trains slowly, reporting every epoch."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from lfd_study.study.protocol_settings import Settings
from lfd_study.study.training.backends import (
    DemoTrajectory,
    FeatureRidgeBackend,
    TrainOutcome,
    TrainProgress,
)

EPOCHS = 200


class SlowBackend(FeatureRidgeBackend):
    name = "slow_feature_ridge"

    def train(
        self,
        demos: Sequence[DemoTrajectory],
        *,
        preset: str,
        seed: int,
        settings: Settings,
        progress: Callable[[TrainProgress], None],
    ) -> TrainOutcome:
        for epoch in range(EPOCHS):
            progress(TrainProgress(epoch, EPOCHS, 1.0 / (epoch + 1), None))
            time.sleep(0.05)
        return super().train(demos, preset=preset, seed=seed, settings=settings, progress=progress)


def make() -> SlowBackend:
    return SlowBackend()
