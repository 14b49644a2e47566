"""Statistics, CSV output and progress plumbing shared by the experiments.

Experiments stay free of any terminal library: they report progress through a plain
callback so the CLI can drive a rich progress bar and the tests can pass nothing.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

Advance = Callable[[int], None]
"""Called with the number of work units just finished (e.g. environments, trials)."""


def no_progress(_: int) -> None:
    """The default progress sink: experiments run silently unless the caller asks."""


@dataclass(frozen=True)
class MeanSE:
    """Mean and standard error of the mean over independent repetitions."""

    mean: float
    se: float


def mean_se(values: ArrayLike) -> MeanSE:
    """Mean ± SE (ddof = 1); a single repetition has SE 0 rather than NaN."""
    array = np.asarray(values, dtype=float).ravel()
    if array.size == 0:
        raise ValueError("mean_se needs at least one value")
    se = float(array.std(ddof=1) / np.sqrt(array.size)) if array.size > 1 else 0.0
    return MeanSE(float(array.mean()), se)


def columns_mean_se(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column mean and SE of a (repetitions × points) array."""
    if values.ndim != 2 or values.shape[0] == 0:
        raise ValueError(f"expected a non-empty (repetitions, points) array, got {values.shape}")
    mean = values.mean(axis=0)
    if values.shape[0] == 1:
        return mean, np.zeros_like(mean)
    return mean, values.std(axis=0, ddof=1) / np.sqrt(values.shape[0])


def write_csv(path: Path, rows: Sequence[Mapping[str, object]]) -> Path:
    """Write rows (dicts sharing the first row's keys) as CSV, creating the folder."""
    if not rows:
        raise ValueError(f"no rows to write to {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def spawn(rng: np.random.Generator, count: int) -> list[np.random.Generator]:
    """Independent child generators, so repetition i is reproducible on its own."""
    return rng.spawn(count)
