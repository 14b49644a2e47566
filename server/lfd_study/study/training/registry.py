"""The learning backends by name: what ``--backend`` and ``LFD_LEARNING_BACKEND`` pick.

Torch is imported only when ``"torch"`` is asked for (a second or two and a few hundred MB
that the ridge backend's tests and quick simulations do not need).
"""

from __future__ import annotations

import importlib

from lfd_study.study.training.backends import FeatureRidgeBackend, LearningBackend


def load_backend(spec: str) -> LearningBackend:
    """``"torch"`` (the project's CNN), ``"feature_ridge"``, or ``"module:factory"``."""
    if spec == "feature_ridge":
        return FeatureRidgeBackend()
    if spec == "torch":
        from lfd_study.study.training.torch_backend import TorchBackend  # torch on demand

        return TorchBackend()
    module_name, _, attr = spec.partition(":")
    if not attr:
        raise ValueError(f"unknown learning backend {spec!r}")
    factory = getattr(importlib.import_module(module_name), attr)
    backend: LearningBackend = factory()
    return backend
