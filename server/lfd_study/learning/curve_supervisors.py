"""The synthetic supervisors and label noises a learning curve is run with, by name.

`learn-curve`, `ablate` and their tests name a supervisor (`planning`, `committed`,
`committed-retract`) and a noise (`none`, `gaussian:STD`, ...) as text; this module is the
one place those names become objects.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from lfd_study.sim.config import WorldConfig
from lfd_study.sim.rollout import Policy
from lfd_study.supervisors import (
    AxisGaussianLabelNoise,
    GaussianLabelNoise,
    LabelNoise,
    RandomLabelNoise,
    RetroactiveLabelNoise,
    ScriptedSupervisor,
)
from lfd_study.supervisors.committed import CommittedSupervisor

SupervisorKind = Literal["planning", "committed", "committed-retract"]
SUPERVISORS: tuple[SupervisorKind, ...] = ("planning", "committed", "committed-retract")


def make_supervisor(kind: str, config: WorldConfig) -> Policy:
    """`planning` (re-plans every state, may retreat), `committed` (never retreats) or
    `committed-retract` (committed, but retracts straight towards its push when the tip
    is past it)."""
    if kind == "planning":
        return ScriptedSupervisor(config)
    if kind in ("committed", "committed-retract"):
        return CommittedSupervisor(config, may_retract=kind == "committed-retract")
    raise ValueError(f"unknown supervisor {kind!r}; use one of {SUPERVISORS}")


def make_noise(spec: str, rng: np.random.Generator) -> LabelNoise | None:
    """`none`, `gaussian:STD`, `axes:ROT_SD,EXT_SD` (per-axis, e.g. the calibrated
    participants' `axes:0.1,0.1` teleoperation and `axes:0.42,0.9` labels), `random:P` or
    `retro:ANGLE_RAD,SHRINK,MISSING_P`."""
    kind, _, args = spec.strip().partition(":")
    try:
        values = [float(v) for v in args.split(",")] if args else []
    except ValueError:
        raise ValueError(f"bad noise spec {spec!r}: arguments must be numbers") from None
    if kind == "none" and not values:
        return None
    if kind == "gaussian" and len(values) == 1:
        return GaussianLabelNoise(values[0], rng)
    if kind == "axes" and len(values) == 2:
        return AxisGaussianLabelNoise(values[0], values[1], rng)
    if kind == "random" and len(values) == 1:
        return RandomLabelNoise(values[0], rng)
    if kind == "retro" and len(values) == 3:
        return RetroactiveLabelNoise(values[0], values[1], values[2], rng)
    raise ValueError(
        f"bad noise spec {spec!r}: use none, gaussian:STD, axes:ROT_SD,EXT_SD, random:P or "
        "retro:ANGLE,SHRINK,MISSING"
    )
