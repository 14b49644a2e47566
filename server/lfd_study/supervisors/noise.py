"""Noise models that turn the scripted supervisor into synthetic participants.

Each model is seeded through the generator it is given and acts on normalised controls in
[-1, 1]²; the result is clipped back into that box. `apply` returns None for a label the
participant did not give.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class LabelNoise(Protocol):
    """A way of corrupting a supervisor's label."""

    def apply(self, control: FloatArray) -> FloatArray | None: ...


def _as_control(control: npt.ArrayLike) -> FloatArray:
    return np.asarray(control, dtype=np.float64).reshape(2)


class NoNoise:
    """The perfect participant (useful as a default)."""

    def apply(self, control: FloatArray) -> FloatArray | None:
        return _as_control(control).copy()


class GaussianLabelNoise:
    """Additive isotropic Gaussian noise of `std` (normalised units): an unsteady hand."""

    def __init__(self, std: float, rng: np.random.Generator) -> None:
        if std < 0:
            raise ValueError("std must be non-negative")
        self.std, self.rng = std, rng

    def apply(self, control: FloatArray) -> FloatArray | None:
        noisy = _as_control(control) + self.rng.normal(0.0, self.std, size=2)
        return np.asarray(np.clip(noisy, -1.0, 1.0))


class AxisGaussianLabelNoise:
    """Zero-mean Gaussian noise with its own SD per axis (rotation, extension), clipped.

    The state-independent part of `participants.RelabelModel` / `TeleopModel`, for callers
    that hand a noise model one control at a time (the learning curves' labeller): the
    calibrated SDs without the lag, delay and near-contact terms, which need the states.
    """

    def __init__(self, rotation_sd: float, extension_sd: float, rng: np.random.Generator) -> None:
        if rotation_sd < 0 or extension_sd < 0:
            raise ValueError("SDs must be non-negative")
        self.sd, self.rng = np.array([rotation_sd, extension_sd]), rng

    def apply(self, control: FloatArray) -> FloatArray | None:
        noisy = _as_control(control) + self.rng.normal(0.0, 1.0, size=2) * self.sd
        return np.asarray(np.clip(noisy, -1.0, 1.0))


class RandomLabelNoise:
    """With probability `p` the label is replaced by a uniform random control.

    The paper's simulated noisy supervisor (section IV) uses p = 0.3.
    """

    def __init__(self, p: float, rng: np.random.Generator) -> None:
        if not 0.0 <= p <= 1.0:
            raise ValueError("p must be a probability")
        self.p, self.rng = p, rng

    def apply(self, control: FloatArray) -> FloatArray | None:
        if self.rng.random() < self.p:
            return np.asarray(self.rng.uniform(-1.0, 1.0, size=2))
        return _as_control(control).copy()


class RetroactiveLabelNoise:
    """A person labelling a replay without seeing the effect of their label.

    Their arrow is turned by a Gaussian angle (`angle_std_rad`), shortened by the factor
    `shrink` (people under-command when they cannot see the outcome), and with probability
    `missing_p` they give no label at all.
    """

    def __init__(
        self, angle_std_rad: float, shrink: float, missing_p: float, rng: np.random.Generator
    ) -> None:
        if angle_std_rad < 0 or not 0.0 <= shrink <= 1.0 or not 0.0 <= missing_p <= 1.0:
            raise ValueError("need angle_std_rad >= 0, shrink in [0, 1], missing_p in [0, 1]")
        self.angle_std_rad, self.shrink, self.missing_p = angle_std_rad, shrink, missing_p
        self.rng = rng

    def apply(self, control: FloatArray) -> FloatArray | None:
        if self.rng.random() < self.missing_p:
            return None
        angle = float(self.rng.normal(0.0, self.angle_std_rad))
        c, s = math.cos(angle), math.sin(angle)
        x, y = _as_control(control)
        turned = np.array([c * x - s * y, s * x + c * y]) * self.shrink
        return np.asarray(np.clip(turned, -1.0, 1.0))
