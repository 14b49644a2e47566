"""Supervisors of the singulation task: the scripted state-feedback supervisor, noise
models that make synthetic participants of it, and a policy seen through such noise."""

from __future__ import annotations

from lfd_study.supervisors.noise import (
    AxisGaussianLabelNoise,
    GaussianLabelNoise,
    LabelNoise,
    NoNoise,
    RandomLabelNoise,
    RetroactiveLabelNoise,
)
from lfd_study.supervisors.noisy_policy import NoisyPolicy
from lfd_study.supervisors.scripted import ScriptedSupervisor, SupervisorParams

__all__ = [
    "AxisGaussianLabelNoise",
    "GaussianLabelNoise",
    "LabelNoise",
    "NoNoise",
    "NoisyPolicy",
    "RandomLabelNoise",
    "RetroactiveLabelNoise",
    "ScriptedSupervisor",
    "SupervisorParams",
]
