"""Model selection never reads the policy's own data; Table I's test split stays unseen."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch

from lfd_study.learning import training
from lfd_study.learning.dataset import Dataset
from lfd_study.learning.presets import FAST, PAPER, TABLE1_TEST_FRACTION, CnnConfig
from lfd_study.learning.training import splits, train_policy

Blobs = Callable[[int, int, int, np.random.Generator], Dataset]


def _labelled_by_trajectory(n_trajectories: int, steps: int, resolution: int = 24) -> Dataset:
    """Trajectory i's every label is (i / 100, −i / 100): a label names its trajectory."""
    rng = np.random.default_rng(0)
    trajectories = []
    for i in range(n_trajectories):
        obs = (rng.random((steps, resolution, resolution)) < 0.1).astype(np.uint8)
        controls = np.tile(np.array([i / 100, -i / 100], np.float32), (steps, 1))
        trajectories.append((obs, controls))
    return Dataset.from_trajectories(trajectories)


def _trajectories_of(data: Dataset | None) -> set[int]:
    if data is None:
        return set()
    return {round(float(u) * 100) for u in data.controls[:, 0]}


def test_presets_select_nothing_on_their_own_data_and_hold_out_table1() -> None:
    for preset in (FAST, PAPER):
        assert preset.selection == "last"
        assert preset.validation_fraction == 0.0
        assert preset.test_fraction == pytest.approx(10 / 60)
    assert pytest.approx(10 / 60) == TABLE1_TEST_FRACTION


def test_table1_test_split_is_disjoint_from_validation_and_training() -> None:
    data = _labelled_by_trajectory(60, 3)
    config = CnnConfig(name="split", resolution=24, validation_fraction=0.2, test_fraction=10 / 60)
    for seed in range(5):
        parts = splits(data, config, seed)
        train, val, test = (
            _trajectories_of(d) for d in (parts.train, parts.validation, parts.test)
        )
        assert len(test) == 10, "the paper's 10 of 60"
        assert len(val) == 12
        assert not train & val
        assert not train & test
        assert not val & test
        assert train | val | test == set(range(60))
    # The validation fraction never moves the test split.
    other = CnnConfig(name="split2", resolution=24, validation_fraction=0.0, test_fraction=10 / 60)
    assert _trajectories_of(splits(data, other, 3).test) == _trajectories_of(
        splits(data, config, 3).test
    )


def test_training_never_fits_or_selects_on_the_test_split(monkeypatch: Any) -> None:
    """Every loss the trainer computes, with its targets: none is from Table I's split."""
    data = _labelled_by_trajectory(12, 4)
    selection = _labelled_by_trajectory(15, 4).select_trajectories(np.arange(12, 15))
    seen: list[tuple[bool, set[int]]] = []
    real = training.training_loss

    def spy(config: CnnConfig, raw: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        labels = {round(float(u) * 100) for u in target[:, 0]}
        seen.append((torch.is_grad_enabled(), labels))
        return real(config, raw, target)

    monkeypatch.setattr(training, "training_loss", spy)
    for mode in ("last", "best"):
        seen.clear()
        config = CnnConfig(
            name=f"spy-{mode}",
            resolution=24,
            max_epochs=3,
            selection=mode,  # type: ignore[arg-type]
            validation_fraction=0.25 if mode == "last" else 0.0,
            test_fraction=0.25,
            batch_size=8,
            input_scale=10.0,
        )
        parts = splits(data, config, 0)
        train_policy(data, config, seed=0, selection=selection if mode == "best" else None)
        fitted = set().union(*(labels for grad, labels in seen if grad))
        scored = set().union(*(labels for grad, labels in seen if not grad))
        assert fitted == _trajectories_of(parts.train)
        test = _trajectories_of(parts.test)
        assert len(test) == 3
        assert not (fitted | scored) & test
        if mode == "best":
            assert scored == {12, 13, 14}, "selection reads only the caller's selection set"
        else:
            assert scored == _trajectories_of(parts.validation), "a monitor, never selected on"


def test_no_policy_is_restored_before_the_minimum_epoch(blob_dataset: Blobs) -> None:
    """A selection set that an untrained net fits best (all labels 0) cannot pull it back."""
    data = blob_dataset(8, 8, 24, np.random.default_rng(0))
    zeros = Dataset(
        data.observations[:16], np.zeros((16, 2), np.float32), np.zeros(16, np.int64), 1
    )
    base = {
        "name": "restore",
        "resolution": 24,
        "max_epochs": 12,
        "patience": 50,
        "selection": "best",
        "input_scale": 10.0,
        "learning_rate": 0.05,
        "batch_size": 16,
    }
    free = train_policy(data, CnnConfig(**base), seed=0, selection=zeros).metadata
    assert free.best_epoch < 3, "the trap works: without a floor an early epoch wins"
    floored = CnnConfig(**{**base, "min_restore_epoch": 8})
    meta = train_policy(data, floored, seed=0, selection=zeros).metadata
    assert 8 <= meta.best_epoch <= 12
    last = CnnConfig(**{**base, "selection": "last", "validation_fraction": 0.25})
    kept = train_policy(data, last, seed=0).metadata
    assert kept.best_epoch == kept.epochs == 12, "fixed epochs keep the last weights"


def test_selecting_without_a_selection_set_is_refused(blob_dataset: Blobs) -> None:
    data = blob_dataset(4, 4, 24, np.random.default_rng(0))
    config = CnnConfig(name="needs-sel", resolution=24, max_epochs=2, selection="best")
    with pytest.raises(ValueError, match="selection set"):
        train_policy(data, config)
