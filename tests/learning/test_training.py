from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from lfd_study.learning.dataset import Dataset
from lfd_study.learning.network import Net6
from lfd_study.learning.policies import CnnPolicy, PolicyMismatchError, load_policy
from lfd_study.learning.presets import FAST, PAPER, CnnConfig, LinearConfig, get_preset
from lfd_study.learning.training import TrainingProgress, train_policy

Blobs = Callable[[int, int, int, np.random.Generator], Dataset]

TINY = CnnConfig(
    name="tiny",
    resolution=24,
    max_epochs=150,
    patience=150,
    input_scale=10.0,
    validation_fraction=0.0,
    batch_size=20,
)


def test_net6_shapes_follow_the_paper() -> None:
    net = Net6(PAPER)
    assert net.conv.weight.shape == (5, 1, 11, 11)
    assert net.fc.weight.shape == (128, 5 * 250 * 250)
    assert net.out.weight.shape == (2, 128)
    with torch.no_grad():
        y = net(torch.zeros(3, 250, 250, dtype=torch.uint8))
    assert y.shape == (3, 2)
    assert float(y.abs().max()) < 1.0


def test_presets_are_registered_by_name() -> None:
    assert get_preset("paper") is PAPER
    assert get_preset("fast") is FAST
    paper = (PAPER.resolution, PAPER.learning_rate, PAPER.momentum, PAPER.batch_size)
    assert paper == (250, 0.003, 0.9, 200)
    assert (PAPER.weight_std, PAPER.bias_std, PAPER.input_scale) == (0.005, 0.01, 1.0)
    with pytest.raises(KeyError, match="unknown policy preset"):
        get_preset("nope")


def test_cnn_overfits_a_tiny_dataset(blob_dataset: Blobs) -> None:
    data = blob_dataset(4, 10, 24, np.random.default_rng(0))
    baseline = float((0.5 * (data.controls - data.controls.mean(0)) ** 2).mean())
    policy = train_policy(data, TINY, seed=0)
    error = float((0.5 * (policy.predict(data.observations) - data.controls) ** 2).mean())
    assert error < 0.02 * baseline


def test_training_is_deterministic_and_seeded(blob_dataset: Blobs) -> None:
    data = blob_dataset(6, 8, 24, np.random.default_rng(1))
    config = CnnConfig(name="det", resolution=24, max_epochs=3, input_scale=10.0)
    a, b = (train_policy(data, config, seed=3) for _ in range(2))
    c = train_policy(data, config, seed=4)
    assert all(isinstance(p, CnnPolicy) for p in (a, b, c))
    assert isinstance(a, CnnPolicy)
    assert isinstance(b, CnnPolicy)
    assert isinstance(c, CnnPolicy)
    for (name, wa), wb in zip(a.net.state_dict().items(), b.net.state_dict().values(), strict=True):
        assert torch.equal(wa, wb), name
    assert not torch.equal(a.net.fc.weight, c.net.fc.weight)


def test_early_stopping_and_progress_reports(blob_dataset: Blobs) -> None:
    data = blob_dataset(10, 8, 24, np.random.default_rng(2))
    selection = blob_dataset(4, 8, 24, np.random.default_rng(3))
    config = CnnConfig(
        name="es",
        resolution=24,
        max_epochs=200,
        patience=2,
        selection="best",
        input_scale=10.0,
        learning_rate=0.05,
    )
    reports: list[TrainingProgress] = []
    policy = train_policy(data, config, seed=0, progress=reports.append, selection=selection)
    assert reports[0].epoch == 0
    assert [r.epoch for r in reports] == list(range(len(reports)))
    assert all(r.validation_loss is not None for r in reports[1:])
    meta = policy.metadata
    assert meta.stopped_early
    assert meta.epochs < 200
    assert meta.epochs == meta.best_epoch + config.patience
    losses = [r.validation_loss for r in reports[1:]]
    assert meta.validation_loss == min(v for v in losses if v is not None)


def test_linear_policy_recovers_a_linear_map() -> None:
    rng = np.random.default_rng(0)
    obs = (rng.random((400, 16, 16)) < 0.5).astype(np.uint8)
    config = LinearConfig(name="lin", resolution=16, feature_resolution=4, ridge=0.0)
    features = obs.reshape(400, 4, 4, 4, 4).mean(axis=(2, 4)).reshape(400, 16)
    true_w = rng.normal(0, 0.3, (16, 2))
    controls = np.clip(features @ true_w - 0.5 * true_w.sum(0) * 0.5 + 0.1, -1, 1)
    data = Dataset(obs, controls.astype(np.float32), np.arange(400, dtype=np.int64) // 10, 40)
    policy = train_policy(data, config)
    assert np.abs(policy.predict(obs) - controls).max() < 1e-4


def test_save_load_round_trip_and_mismatch(tmp_path: Path, blob_dataset: Blobs) -> None:
    data = blob_dataset(3, 5, 24, np.random.default_rng(0))
    data = Dataset(data.observations, data.controls, data.trajectory_ids, 3, {"bounds": (1, 2)})
    config = CnnConfig(name="rt", resolution=24, max_epochs=2, input_scale=10.0)
    policy = train_policy(data, config, seed=7)
    path = policy.save(tmp_path / "sub" / "policy.pt")
    assert not list(path.parent.glob("*.tmp"))
    loaded = load_policy(path, expected_config=config, expected_world={"bounds": [1, 2]})
    assert np.array_equal(loaded.predict(data.observations), policy.predict(data.observations))
    meta = loaded.metadata
    assert (meta.n_trajectories, meta.n_pairs, meta.seed) == (3, 15, 7)
    assert meta.architecture["resolution"] == 24
    assert meta.versions["torch"] == torch.__version__
    assert meta.world == {"bounds": [1, 2]}

    with pytest.raises(PolicyMismatchError, match="input_scale"):
        load_policy(path, expected_config=CnnConfig(name="rt", resolution=24, max_epochs=2))
    with pytest.raises(PolicyMismatchError, match="another world"):
        load_policy(path, expected_world={"bounds": [1, 3]})
    (tmp_path / "junk.pt").write_bytes(b"not a policy")
    with pytest.raises(PolicyMismatchError, match="not a readable policy"):
        load_policy(tmp_path / "junk.pt")


def test_linear_save_load(tmp_path: Path, blob_dataset: Blobs) -> None:
    data = blob_dataset(3, 5, 16, np.random.default_rng(0))
    config = LinearConfig(name="lin16", resolution=16, feature_resolution=8)
    policy = train_policy(data, config)
    loaded = load_policy(policy.save(tmp_path / "lin.pt"), expected_config=config)
    assert np.array_equal(loaded.predict(data.observations), policy.predict(data.observations))


def test_resolution_mismatch_is_refused(blob_dataset: Blobs) -> None:
    data = blob_dataset(2, 3, 16, np.random.default_rng(0))
    with pytest.raises(ValueError, match="expects 32 px"):
        train_policy(data, FAST)


def test_early_stopping_waits_for_min_epochs(blob_dataset: Blobs) -> None:
    data = blob_dataset(10, 8, 24, np.random.default_rng(2))
    config = CnnConfig(
        name="floor",
        resolution=24,
        max_epochs=200,
        min_epochs=12,
        patience=1,
        selection="best",
        input_scale=10.0,
        learning_rate=0.05,
    )
    selection = blob_dataset(4, 8, 24, np.random.default_rng(3))
    meta = train_policy(data, config, seed=0, selection=selection).metadata
    assert 12 <= meta.epochs < 200
    assert meta.best_epoch <= meta.epochs


def test_images_prepared_once_give_the_per_batch_bits() -> None:
    """Training casts and scales the whole set once (`Net6.prepare`) and indexes it: the
    network must see exactly what it saw when each minibatch was cast on its own."""
    net = Net6(FAST)
    images = torch.from_numpy((np.random.default_rng(0).random((7, 32, 32)) > 0.7).astype(np.uint8))
    prepared = net.prepare(images)
    with torch.no_grad():
        whole = net.raw_prepared(prepared[2:5])
        per_batch = net.raw(images[2:5])
    assert prepared.dtype == torch.float32
    assert torch.equal(whole, per_batch)
