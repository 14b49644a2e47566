"""Supervisors of the singulation task: the scripted state-feedback supervisor, noise
models that make synthetic participants of it, and rollout helpers."""

from __future__ import annotations

from lfd_study.supervisors.noise import (
    AxisGaussianLabelNoise,
    GaussianLabelNoise,
    LabelNoise,
    NoNoise,
    RandomLabelNoise,
    RetroactiveLabelNoise,
)
from lfd_study.supervisors.rollout import Rollout, SupportsAct, rollout, rollout_supervisor
from lfd_study.supervisors.scripted import ScriptedSupervisor, SupervisorParams

__all__ = [
    "AxisGaussianLabelNoise",
    "GaussianLabelNoise",
    "LabelNoise",
    "NoNoise",
    "RandomLabelNoise",
    "RetroactiveLabelNoise",
    "Rollout",
    "ScriptedSupervisor",
    "SupervisorParams",
    "SupportsAct",
    "rollout",
    "rollout_supervisor",
]
