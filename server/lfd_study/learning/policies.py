"""Trained policies: the CNN and the linear ablation, with their metadata and files.

A policy maps a batch of binary observations (B, R, R) to normalised controls (B, 2) with
`predict`; it knows nothing of the simulator (`observations.StatePolicy` renders states
for it). Its file carries everything needed to trust it later — preset, architecture,
the world config the images came from (bounds: the normalisation), data set size, seed,
library versions — and loading checks the caller's expectations against it, failing
loudly on any mismatch rather than running a policy on images it was not trained for.
"""

from __future__ import annotations

import json
import os
import pickle
import platform
import tempfile
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from numpy.typing import NDArray

from lfd_study.learning.network import Net6, TiledHead
from lfd_study.learning.presets import (
    CnnConfig,
    LinearConfig,
    PolicyConfig,
    config_from_dict,
)

FILE_FORMAT = "lfd-study-policy/1"


class PolicyMismatchError(ValueError):
    """A saved policy does not match the settings it is being loaded for."""


@dataclass(frozen=True)
class PolicyMetadata:
    """What a policy was trained on and with; saved alongside its weights."""

    config: dict[str, Any]
    world: dict[str, Any] | None
    n_trajectories: int
    n_pairs: int
    seed: int
    epochs: int = 0
    best_epoch: int = 0
    train_loss: float | None = None
    validation_loss: float | None = None
    stopped_early: bool = False
    train_seconds: float = 0.0
    versions: dict[str, str] = field(default_factory=lambda: library_versions())

    @property
    def architecture(self) -> dict[str, Any]:
        return config_from_dict(self.config).architecture()

    @property
    def normalisation(self) -> dict[str, Any] | None:
        """The control bounds that map [-1, 1] to physical units (from the world config)."""
        if self.world is None:
            return None
        bounds = self.world.get("bounds")
        return dict(bounds) if isinstance(bounds, Mapping) else None

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["architecture"] = self.architecture
        out["normalisation"] = self.normalisation
        return out


def jsonable(data: Mapping[str, Any]) -> dict[str, Any]:
    """`data` as JSON would return it (tuples → lists): the form compared on load."""
    out: dict[str, Any] = json.loads(json.dumps(dict(data)))
    return out


def library_versions() -> dict[str, str]:
    from lfd_study import __version__ as lfd_version

    return {
        "lfd_study": str(lfd_version),
        "torch": str(torch.__version__),
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


class ImagePolicy(Protocol):
    """Binary observations → normalised controls, deterministic."""

    @property
    def config(self) -> PolicyConfig: ...

    @property
    def metadata(self) -> PolicyMetadata: ...

    def predict(self, observations: NDArray[np.uint8]) -> NDArray[np.float32]: ...

    def save(self, path: str | os.PathLike[str]) -> Path: ...

    @property
    def nbytes(self) -> int:
        """Memory its weights hold (what a server's policy cache budgets)."""
        ...


def _check_observations(observations: NDArray[np.uint8], resolution: int) -> None:
    if observations.ndim != 3 or observations.shape[1:] != (resolution, resolution):
        raise ValueError(
            f"expected observations (B, {resolution}, {resolution}), got {observations.shape}"
        )


class CnnPolicy:
    """The trained `Net6` in eval mode on its device."""

    def __init__(self, net: Net6, config: CnnConfig, metadata: PolicyMetadata) -> None:
        self.net = net.eval()
        self._config = config
        self._metadata = metadata
        self._head: TiledHead | None = None

    @property
    def config(self) -> CnnConfig:
        return self._config

    @property
    def metadata(self) -> PolicyMetadata:
        return self._metadata

    @property
    def device(self) -> torch.device:
        return self.net.conv.weight.device

    @property
    def nbytes(self) -> int:
        # Twice the parameters: the dense layers' transposed copies of `TiledHead`.
        return 2 * sum(p.numel() * p.element_size() for p in self.net.parameters())

    def warm(self) -> None:
        """Run one blank image through the single-image path twice: its first call traces it
        (~10 ms) and its second optimises the trace (~3 ms). A server does this when it loads
        the policy, so that the cost never lands on a live rollout's step."""
        blank = np.zeros((1, self._config.resolution, self._config.resolution), np.uint8)
        for _ in range(2):
            self.predict(blank)

    def predict(self, observations: NDArray[np.uint8]) -> NDArray[np.float32]:
        _check_observations(observations, self._config.resolution)
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(observations)).to(self.device)
            if self._config.batch_invariant:
                if self._head is None:
                    self._head = TiledHead(self.net)
                y = self._head(x)
            else:
                y = self.net(x)
        out: NDArray[np.float32] = y.cpu().numpy().astype(np.float32, copy=False)
        return out

    def save(self, path: str | os.PathLike[str]) -> Path:
        state = {k: v.detach().cpu() for k, v in self.net.state_dict().items()}
        return _save(path, "cnn", self._config, self._metadata, state)


class LinearPolicy:
    """Ridge regression on average-pooled pixels; outputs clipped to [-1, 1]."""

    def __init__(
        self, weights: NDArray[np.float64], config: LinearConfig, metadata: PolicyMetadata
    ) -> None:
        expected = (config.feature_resolution**2 + 1, 2)
        if weights.shape != expected:
            raise ValueError(f"linear weights must be {expected}, got {weights.shape}")
        self.weights = weights
        self._config = config
        self._metadata = metadata

    @property
    def config(self) -> LinearConfig:
        return self._config

    @property
    def nbytes(self) -> int:
        return int(self.weights.nbytes)

    @property
    def metadata(self) -> PolicyMetadata:
        return self._metadata

    def predict(self, observations: NDArray[np.uint8]) -> NDArray[np.float32]:
        _check_observations(observations, self._config.resolution)
        features = linear_features(observations, self._config)
        return np.clip(features @ self.weights, -1.0, 1.0).astype(np.float32)

    def save(self, path: str | os.PathLike[str]) -> Path:
        state = {"weights": torch.from_numpy(self.weights.copy())}
        return _save(path, "linear", self._config, self._metadata, state)


def linear_features(observations: NDArray[np.uint8], config: LinearConfig) -> NDArray[np.float64]:
    """Pooled pixel occupancy (B, F²) plus a constant column: the linear policy's input."""
    b, r = observations.shape[0], config.resolution
    f = config.feature_resolution
    k = r // f
    pooled = observations.reshape(b, f, k, f, k).mean(axis=(2, 4), dtype=np.float64)
    return np.concatenate([pooled.reshape(b, f * f), np.ones((b, 1))], axis=1)


def _save(
    path: str | os.PathLike[str],
    kind: str,
    config: PolicyConfig,
    metadata: PolicyMetadata,
    state: dict[str, torch.Tensor],
) -> Path:
    """Write atomically: a temporary file in the same folder, fsync, then rename."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FILE_FORMAT,
        "kind": kind,
        "config": config.to_dict(),
        "metadata": metadata.to_dict(),
        "state": state,
    }
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            torch.save(payload, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    dir_fd = os.open(target.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return target


def load_policy(
    path: str | os.PathLike[str],
    *,
    expected_config: PolicyConfig | None = None,
    expected_world: Mapping[str, Any] | None = None,
    device: str | torch.device | None = None,
) -> CnnPolicy | LinearPolicy:
    """Load a saved policy, checking it against the settings the caller will use it with.

    `expected_config` must equal the saved preset field by field; `expected_world` (a
    `WorldConfig.to_dict()`) must equal the saved world config — a policy trained with
    other control bounds or another renderer resolution would silently act wrongly.
    """
    try:
        payload = torch.load(Path(path), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError) as error:
        raise PolicyMismatchError(f"{path}: not a readable policy file ({error})") from None
    if not isinstance(payload, dict) or payload.get("format") != FILE_FORMAT:
        raise PolicyMismatchError(f"{path}: not a {FILE_FORMAT} file")
    try:
        config = config_from_dict(dict(payload["config"]))
        meta_dict = dict(payload["metadata"])
        meta_dict.pop("architecture", None)
        meta_dict.pop("normalisation", None)
        metadata = PolicyMetadata(**meta_dict)
    except (KeyError, TypeError, ValueError) as error:
        raise PolicyMismatchError(f"{path}: unreadable policy settings ({error})") from None
    if expected_config is not None and expected_config != config:
        diff = _diff(expected_config.to_dict(), config.to_dict())
        raise PolicyMismatchError(f"{path}: policy preset differs from expected: {diff}")
    if expected_world is not None and jsonable(expected_world) != metadata.world:
        diff = _diff(jsonable(expected_world), metadata.world or {})
        raise PolicyMismatchError(f"{path}: policy was trained for another world: {diff}")
    state = payload["state"]
    if payload["kind"] == "cnn" and isinstance(config, CnnConfig):
        net = Net6(config)
        try:
            net.load_state_dict(state, strict=True)
        except RuntimeError as error:
            message = f"{path}: weights do not fit preset {config.name!r}: {error}"
            raise PolicyMismatchError(message) from None
        return CnnPolicy(net.to(device or "cpu"), config, metadata)
    if payload["kind"] == "linear" and isinstance(config, LinearConfig):
        try:
            return LinearPolicy(state["weights"].numpy().astype(np.float64), config, metadata)
        except ValueError as error:
            raise PolicyMismatchError(f"{path}: {error}") from None
    raise PolicyMismatchError(f"{path}: kind {payload['kind']!r} does not match its config")


def _diff(expected: Mapping[str, Any], actual: Mapping[str, Any]) -> dict[str, Any]:
    keys = sorted(set(expected) | set(actual))
    return {
        k: {"expected": expected.get(k), "saved": actual.get(k)}
        for k in keys
        if expected.get(k) != actual.get(k)
    }
