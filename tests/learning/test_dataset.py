from __future__ import annotations

import numpy as np
import pytest

from lfd_study.learning.dataset import Dataset


def _tiny(n_traj: int = 5, steps: int = 4, r: int = 8) -> Dataset:
    trajectories = [
        (
            np.full((steps, r, r), i % 2, np.uint8),
            np.full((steps, 2), i / n_traj, np.float32),
        )
        for i in range(n_traj)
    ]
    return Dataset.from_trajectories(trajectories)


def test_from_trajectories_keeps_trajectory_ids() -> None:
    data = _tiny()
    assert len(data) == 20
    assert data.n_trajectories == 5
    assert data.trajectory_ids.tolist() == [i for i in range(5) for _ in range(4)]


def test_split_holds_out_whole_trajectories() -> None:
    data = _tiny(n_traj=10)
    train, val = data.split_by_trajectory(0.2, np.random.default_rng(0))
    assert val is not None
    assert (train.n_trajectories, val.n_trajectories) == (8, 2)
    assert len(train) + len(val) == len(data)
    # Each trajectory has a distinct control value: no value may appear on both sides.
    assert not set(train.controls[:, 0].tolist()) & set(val.controls[:, 0].tolist())
    assert np.bincount(val.trajectory_ids).tolist() == [4, 4]


def test_split_needs_two_trajectories() -> None:
    train, val = _tiny(n_traj=1).split_by_trajectory(0.5, np.random.default_rng(0))
    assert val is None
    assert len(train) == 4


@pytest.mark.parametrize(
    ("obs", "ctl"),
    [
        (np.full((2, 8, 8), 255, np.uint8), np.zeros((2, 2), np.float32)),
        (np.zeros((2, 8, 8), np.uint8), np.full((2, 2), 1.5, np.float32)),
        (np.zeros((2, 8, 8), np.uint8), np.zeros((2, 2), np.float64)),
        (np.zeros((2, 8, 6), np.uint8), np.zeros((2, 2), np.float32)),
    ],
)
def test_rejects_bad_arrays(obs: np.ndarray, ctl: np.ndarray) -> None:
    with pytest.raises(ValueError):  # noqa: PT011
        Dataset(obs, ctl, np.zeros(2, np.int64), 1)
