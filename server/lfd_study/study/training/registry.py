"""The learning backends by name: what ``--backend`` and ``LFD_LEARNING_BACKEND`` pick.

Torch is imported only when ``"torch"`` is asked for (a second or two and a few hundred MB
that the ridge backend's tests and quick simulations do not need). `device` is the torch
backend's: ``"auto"`` (CUDA when present), ``"cpu"`` or ``"cuda"`` — the last refused with
:class:`DeviceUnavailableError` where torch sees no CUDA device, rather than training on
the CPU for an hour while the experimenter believes a GPU is doing it.
"""

from __future__ import annotations

import importlib

from lfd_study.study.training.backends import FeatureRidgeBackend, LearningBackend


class DeviceUnavailableError(RuntimeError):
    """The device asked for is not there (or the backend cannot use one)."""


def load_backend(spec: str, *, device: str = "auto", threads: int = 1) -> LearningBackend:
    """``"torch"`` (the project's CNN), ``"feature_ridge"``, or ``"module:factory"``."""
    if spec != "torch" and device == "cuda":
        raise DeviceUnavailableError(f"the {spec!r} backend runs on the CPU only")
    if spec == "feature_ridge":
        return FeatureRidgeBackend()
    if spec == "torch":
        from lfd_study.learning.training import resolve_device  # torch on demand
        from lfd_study.study.training.torch_backend import TorchBackend

        try:
            resolved = resolve_device(device)
        except RuntimeError as exc:
            raise DeviceUnavailableError(str(exc)) from None
        return TorchBackend(threads=threads, device=resolved)
    module_name, _, attr = spec.partition(":")
    if not attr:
        raise ValueError(f"unknown learning backend {spec!r}")
    factory = getattr(importlib.import_module(module_name), attr)
    backend: LearningBackend = factory()
    return backend
