"""Shared fixtures: bounded torch threads, synthetic image data sets."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import torch

from lfd_study.learning.dataset import Dataset


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    """The machine has 2 cores shared by several people: tests use one torch thread."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


BlobFactory = Callable[[int, int, int, np.random.Generator], Dataset]


@pytest.fixture
def blob_dataset() -> BlobFactory:
    """Factory of synthetic image data sets (`_blob_dataset`)."""
    return _blob_dataset


def _blob_dataset(
    n_trajectories: int, steps: int, resolution: int, rng: np.random.Generator
) -> Dataset:
    """A disk drifts across the image; the control is its (scaled) position.

    A smooth function of the image that a small CNN must learn from pixels, standing in
    for the simulator where these tests only concern the learner.
    """
    yy, xx = np.mgrid[0:resolution, 0:resolution]
    trajectories = []
    for _ in range(n_trajectories):
        centre = rng.uniform(0.2, 0.8, 2) * resolution
        velocity = rng.normal(0.0, 0.01 * resolution, 2)
        observations, controls = [], []
        for _ in range(steps):
            centre = np.clip(centre + velocity, 0.15 * resolution, 0.85 * resolution)
            disk = (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 < (0.1 * resolution) ** 2
            observations.append(disk.astype(np.uint8))
            controls.append(np.clip((centre / resolution - 0.5) * 2.5, -1.0, 1.0))
        trajectories.append((np.array(observations), np.array(controls, dtype=np.float32)))
    return Dataset.from_trajectories(trajectories, world={"name": "blobs"})


@pytest.fixture(scope="session")
def world_config() -> Any:
    from lfd_study.sim.config import WorldConfig

    return WorldConfig()


@pytest.fixture(scope="session")
def supervisor_demos(world_config: Any) -> list[Any]:
    """60 scripted-supervisor demonstrations from training stream 0, made once a session."""
    from lfd_study.learning.singulation import SupervisorDemonstrator, TrainingStateStream
    from lfd_study.supervisors import ScriptedSupervisor

    demonstrator = SupervisorDemonstrator(
        world_config, ScriptedSupervisor(world_config), TrainingStateStream(world_config, 0)
    )
    return demonstrator.demonstrate(60, np.random.default_rng(0))


@pytest.fixture(scope="session")
def fast_policy_60(world_config: Any, supervisor_demos: list[Any]) -> Any:
    """The `fast` CNN trained on the 60 demonstrations (one torch thread)."""
    from lfd_study.learning.loops import Aggregate
    from lfd_study.learning.singulation import CnnFitter

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return CnnFitter(world_config, "fast", seed=0).fit(Aggregate(list(supervisor_demos)), None)
    finally:
        torch.set_num_threads(previous)
