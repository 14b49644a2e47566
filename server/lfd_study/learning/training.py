"""Train a policy from a `Dataset`: seeded, early-stopped, with progress reports.

`train_policy` is what the study's worker calls, typically in its own process with
`threads=1` so that training never starves the live sessions on a 2-core machine. On CPU
the result is a deterministic function of (dataset, preset, seed, selection set): one
`torch.Generator` seeded from `seed` draws the initial weights and every minibatch order,
and `numpy.random.Generator`s from the same seed pick the test and validation
trajectories (`splits`). On CUDA, cuDNN's convolution kernels may make the last bits
differ between runs.

Model selection never reads the policy's own data (see `CnnConfig`): either the last
epoch is kept, or the best epoch on a caller's selection set, never before the preset's
`min_restore_epoch`.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from lfd_study.learning.dataset import Dataset
from lfd_study.learning.network import Net6, init_net6, training_loss
from lfd_study.learning.policies import (
    CnnPolicy,
    LinearPolicy,
    PolicyMetadata,
    jsonable,
    linear_features,
)
from lfd_study.learning.presets import CnnConfig, LinearConfig, PolicyConfig, get_preset


@dataclass(frozen=True)
class TrainingProgress:
    """One report per epoch (and one before the first): enough for a progress bar."""

    epoch: int
    max_epochs: int
    step: int
    train_loss: float | None
    validation_loss: float | None
    best_validation_loss: float | None

    @property
    def fraction(self) -> float:
        return min(1.0, self.epoch / self.max_epochs) if self.max_epochs else 1.0


ProgressCallback = Callable[[TrainingProgress], None]


@contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Bound torch's intra-op threads for the block, restoring the previous number."""
    if threads is None:
        yield
        return
    if threads < 1:
        raise ValueError("threads must be ≥ 1")
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def resolve_device(name: str) -> torch.device:
    """``"auto"`` (CUDA when present), ``"cpu"`` or ``"cuda"``; asking for CUDA without it
    raises, naming what torch sees. On CUDA, cuDNN runs its deterministic kernels (no
    autotuning), so a seed trains the same weights run after run on one GPU."""
    if name == "auto":
        device = default_device()
    elif name in ("cpu", "cuda"):
        device = torch.device(name)
    else:
        raise ValueError(f"unknown device {name!r}: auto, cpu or cuda")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise RuntimeError(
                f"CUDA was asked for but torch {torch.__version__} sees no CUDA device "
                f"(built for CUDA {torch.version.cuda or 'none'}; check the driver and "
                "CUDA_VISIBLE_DEVICES, or run with --device cpu)"
            )
        torch.backends.cudnn.deterministic = True
        torch.backends.cudnn.benchmark = False
    return device


@dataclass(frozen=True)
class Splits:
    """Trajectory-level splits of one policy's data set.

    `test` is the paper's Table I hold-out (never trained, validated or selected on);
    `validation` is a monitor carved from the rest (never selected on). Either is `None`
    when the preset asks for none or the data set has too few trajectories.
    """

    train: Dataset
    validation: Dataset | None
    test: Dataset | None


def splits(dataset: Dataset, preset: PolicyConfig, seed: int) -> Splits:
    """The (train, validation, test) trajectories `train_policy` uses for this preset and seed.

    The test split is drawn first and from its own generator, so that the validation
    fraction never changes which trajectories Table I is computed on.
    """
    rest, test = dataset.split_by_trajectory(
        preset.test_fraction, np.random.default_rng([seed, _TEST_STREAM])
    )
    fraction = preset.validation_fraction / (1.0 - preset.test_fraction) if test else 0.0
    if test is None:
        fraction = preset.validation_fraction
    train, validation = rest.split_by_trajectory(
        fraction, np.random.default_rng([seed, _VALIDATION_STREAM])
    )
    return Splits(train, validation, test)


_TEST_STREAM = 1
_VALIDATION_STREAM = 2


def train_policy(
    dataset: Dataset,
    preset: PolicyConfig | str = "fast",
    *,
    seed: int = 0,
    progress: ProgressCallback | None = None,
    threads: int | None = None,
    device: str | torch.device | None = None,
    warm_start: CnnPolicy | LinearPolicy | None = None,
    selection: Dataset | None = None,
) -> CnnPolicy | LinearPolicy:
    """Fit a fresh policy (the paper) or fine-tune `warm_start` on `dataset`.

    `selection` is the selection set of a preset with `selection="best"`: labelled pairs
    from states apart from `dataset` (supervisor demonstrations from a separate stream).
    """
    config = get_preset(preset) if isinstance(preset, str) else preset
    if dataset.resolution != config.resolution:
        raise ValueError(
            f"dataset rendered at {dataset.resolution} px but preset {config.name!r} "
            f"expects {config.resolution} px"
        )
    if len(dataset) == 0:
        raise ValueError("cannot train on an empty dataset")
    with torch_threads(threads):
        if isinstance(config, LinearConfig):
            return _fit_linear(dataset, config, seed)
        if warm_start is not None and not isinstance(warm_start, CnnPolicy):
            raise TypeError("a CNN can only be warm-started from a CNN policy")
        if config.selection == "best" and (selection is None or len(selection) == 0):
            raise ValueError(
                f"preset {config.name!r} selects its epoch on a selection set of "
                "supervisor demonstrations from separate states; none was given"
            )
        return _train_cnn(
            dataset,
            config,
            selection=selection if config.selection == "best" else None,
            seed=seed,
            progress=progress,
            device=torch.device(device) if device is not None else default_device(),
            warm_start=warm_start,
        )


def _train_cnn(
    dataset: Dataset,
    config: CnnConfig,
    *,
    selection: Dataset | None,
    seed: int,
    progress: ProgressCallback | None,
    device: torch.device,
    warm_start: CnnPolicy | None,
) -> CnnPolicy:
    started = time.perf_counter()
    parts = splits(dataset, config, seed)
    train = parts.train
    # What the progress bar shows: the selection set when there is one, else the monitor.
    val = selection if selection is not None else parts.validation
    generator = torch.Generator().manual_seed(seed)
    net = Net6(config)
    if warm_start is not None:
        if warm_start.config.architecture() != config.architecture():
            raise ValueError("warm-start policy has another architecture")
        net.load_state_dict(warm_start.net.state_dict())
    else:
        init_net6(net, config, generator)
    net.to(device)
    optimiser = torch.optim.SGD(net.parameters(), lr=config.learning_rate, momentum=config.momentum)

    # Cast and scale the images once, not per minibatch (`Net6.prepare`: the same bits).
    x_train = net.prepare(torch.from_numpy(train.observations).to(device))
    y_train = torch.from_numpy(train.controls).to(device)
    loss_of = functools.partial(training_loss, config)
    x_val = net.prepare(torch.from_numpy(val.observations).to(device)) if val is not None else None
    y_val = torch.from_numpy(val.controls).to(device) if val is not None else None
    n = len(train)
    steps_per_epoch = math.ceil(n / config.batch_size)
    max_epochs = config.max_epochs
    if config.max_steps is not None:
        max_epochs = min(max_epochs, math.ceil(config.max_steps / steps_per_epoch))

    def report(epoch: int, step: int, tl: float | None, vl: float | None) -> None:
        if progress is not None:
            progress(TrainingProgress(epoch, max_epochs, step, tl, vl, best_loss))

    best_loss: float | None = None
    best_state: dict[str, torch.Tensor] | None = None
    best_epoch = 0
    train_loss: float | None = None
    val_loss: float | None = None
    epochs_since_best = 0
    step = 0
    epoch = 0
    stopped_early = False
    report(0, 0, None, None)
    for epoch in range(1, max_epochs + 1):
        net.train()
        order = torch.randperm(n, generator=generator).to(device)
        total = torch.zeros((), device=device)
        for start in range(0, n, config.batch_size):
            if config.max_steps is not None and step >= config.max_steps:
                break
            idx = order[start : start + config.batch_size]
            loss = loss_of(net.raw_prepared(x_train[idx]), y_train[idx])
            optimiser.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            optimiser.step()
            total += loss.detach() * len(idx)
            step += 1
        train_loss = float(total) / n
        if x_val is not None and y_val is not None:
            val_loss = _mean_loss(net, x_val, y_val, config.batch_size)
            if selection is not None and epoch >= config.min_restore_epoch:
                if best_loss is None or val_loss < best_loss:
                    best_loss, best_epoch, epochs_since_best = val_loss, epoch, 0
                    best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
                else:
                    epochs_since_best += 1
        report(epoch, step, train_loss, val_loss)
        if (
            selection is not None
            and epochs_since_best >= config.patience
            and epoch >= config.min_epochs
        ):
            stopped_early = True
            break
        if config.max_steps is not None and step >= config.max_steps:
            break
    if best_state is not None:
        net.load_state_dict(best_state)
    else:
        best_epoch, best_loss = epoch, val_loss
    metadata = PolicyMetadata(
        config=config.to_dict(),
        world=jsonable(dataset.world) if dataset.world is not None else None,
        n_trajectories=dataset.n_trajectories,
        n_pairs=len(dataset),
        seed=seed,
        epochs=epoch,
        best_epoch=best_epoch,
        train_loss=train_loss,
        validation_loss=best_loss,
        stopped_early=stopped_early,
        train_seconds=time.perf_counter() - started,
    )
    return CnnPolicy(net, config, metadata)


def _mean_loss(net: Net6, x: torch.Tensor, y: torch.Tensor, batch_size: int) -> float:
    """Mean training loss over prepared images `x` (`Net6.prepare`)."""
    net.eval()
    total = 0.0
    with torch.inference_mode():
        for start in range(0, len(x), batch_size):
            xb, yb = x[start : start + batch_size], y[start : start + batch_size]
            total += float(training_loss(net.config, net.raw_prepared(xb), yb)) * len(xb)
    return total / len(x)


def _fit_linear(dataset: Dataset, config: LinearConfig, seed: int) -> LinearPolicy:
    """Closed-form ridge regression (the bias column is not penalised)."""
    started = time.perf_counter()
    train = splits(dataset, config, seed).train
    features = linear_features(train.observations, config)
    targets = train.controls.astype(np.float64)
    penalty = config.ridge * len(train) * np.eye(features.shape[1])
    penalty[-1, -1] = 0.0
    gram = features.T @ features + penalty
    solution = np.linalg.lstsq(gram, features.T @ targets, rcond=None)[0]
    weights: NDArray[np.float64] = np.asarray(solution, dtype=np.float64)
    residual = np.clip(features @ weights, -1, 1) - targets
    metadata = PolicyMetadata(
        config=config.to_dict(),
        world=jsonable(dataset.world) if dataset.world is not None else None,
        n_trajectories=dataset.n_trajectories,
        n_pairs=len(dataset),
        seed=seed,
        train_loss=float((0.5 * residual**2).mean()),
        train_seconds=time.perf_counter() - started,
    )
    return LinearPolicy(weights, config, metadata)
