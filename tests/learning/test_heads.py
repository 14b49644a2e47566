"""The binned head keeps one of two modes where the paper's regression averages them."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from lfd_study.learning.dataset import Dataset
from lfd_study.learning.network import Net6, init_net6
from lfd_study.learning.policies import CnnPolicy, PolicyMetadata
from lfd_study.learning.presets import CnnConfig
from lfd_study.learning.training import train_policy

Blobs = Callable[[int, int, int, np.random.Generator], Dataset]


def _bimodal(blob_dataset: Blobs) -> Dataset:
    """Each image three times "advance" (+0.9) and twice "back off" (−0.9)."""
    base = blob_dataset(1, 8, 24, np.random.default_rng(0))
    obs = np.repeat(base.observations, 5, axis=0)
    ext = np.tile(np.array([0.9, 0.9, 0.9, -0.9, -0.9], np.float32), len(base))
    controls = np.stack([np.full_like(ext, 0.3), ext], axis=1)
    return Dataset(obs, controls, np.zeros(len(obs), np.int64), 1)


def test_binned_head_answers_the_majority_mode_where_mse_stalls(blob_dataset: Blobs) -> None:
    data = _bimodal(blob_dataset)
    common = {"resolution": 24, "max_epochs": 150, "input_scale": 10.0, "batch_size": 20}
    mse = train_policy(data, CnnConfig(name="mse", **common), seed=0)
    bins = train_policy(data, CnnConfig(name="bins", head="bins", **common), seed=0)
    mse_ext = mse.predict(data.observations)[:, 1]
    bins_out = bins.predict(data.observations)
    assert np.abs(mse_ext - 0.18).max() < 0.2, "regression: the mean of the two modes"
    assert np.abs(bins_out[:, 1] - 0.9).max() < 0.1, "binned: the more frequent mode"
    assert np.abs(bins_out[:, 0] - 0.3).max() < 0.1


def test_binned_predict_is_batch_invariant() -> None:
    config = CnnConfig(name="bins-random", resolution=32, input_scale=8.0, head="bins")
    net = Net6(config)
    init_net6(net, config, torch.Generator().manual_seed(1))
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(30.0)
    policy = CnnPolicy(net, config, PolicyMetadata(config.to_dict(), None, 0, 0, 1))
    obs = (np.random.default_rng(0).random((20, 32, 32)) < 0.2).astype(np.uint8)
    batch = policy.predict(obs)
    assert np.abs(batch).max() <= 1.0
    for i in range(20):
        assert np.array_equal(policy.predict(obs[i : i + 1])[0], batch[i])


def test_a_single_image_runs_traced_and_gives_the_eager_bits() -> None:
    """A live rollout's one-image forward pass is one TorchScript call (it waits for the GIL
    once, not per op: issue 15), from its very first call on; it answers what the op-by-op
    head answers, to the bit."""
    config = CnnConfig(name="bins-random", resolution=32, input_scale=8.0, head="bins")
    net = Net6(config)
    init_net6(net, config, torch.Generator().manual_seed(2))
    policy = CnnPolicy(net, config, PolicyMetadata(config.to_dict(), None, 0, 0, 1))
    obs = (np.random.default_rng(3).random((12, 32, 32)) < 0.2).astype(np.uint8)
    singles = [policy.predict(obs[i : i + 1])[0] for i in range(12)]
    head = policy._head
    assert head is not None
    assert isinstance(head._single, torch.jit.ScriptModule)
    with torch.inference_mode():
        eager = head.eager(torch.from_numpy(obs)).numpy()
    assert all(np.array_equal(s, e) for s, e in zip(singles, eager, strict=True))
    fresh = CnnPolicy(net, config, PolicyMetadata(config.to_dict(), None, 0, 0, 1))
    fresh.warm()
    assert fresh._head is not None
    assert fresh._head._single is not None
