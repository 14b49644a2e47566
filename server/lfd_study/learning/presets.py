"""Policy configurations, one frozen dataclass per policy kind, registered by name.

A preset fixes everything that decides what a trained policy *is* (architecture, input
resolution, optimiser, stopping rule), so that a saved policy can be checked against the
preset it claims to come from. Two CNN presets matter:

- `paper`: the study's network exactly as published (vision-amt `net6`, 250×250 input,
  SGD lr 0.003 momentum 0.9, N(0, 0.005) weights, minibatch 200). It is meant for a GPU:
  on this project's 2-core CPU one 60-demo policy takes ~25 minutes (bench_learning,
  extrapolated). The paper does not say how long it trained; its epochs and early
  stopping (at most 50, at least 25, patience 5) are ours, as is its plain
  (not batch-invariant) inference (see `batch_invariant`).
- `fast`: the same architecture at a small input resolution, picked by measurement on the
  2-core CPU (see `FAST_PRESET_NOTES`). Its deviations from the paper are listed there.

The `linear` preset is the low-expressiveness ablation: ridge least squares on pooled
pixels.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

PolicyKind = Literal["cnn", "linear"]


@dataclass(frozen=True)
class CnnConfig:
    """The paper's network and its training recipe.

    `input_scale` multiplies the binary {0, 1} image before the convolution; the paper
    feeds {0, 1}. `max_steps` caps SGD steps (the original trained for a fixed number of
    iterations); `patience` epochs without validation improvement stop early, but never
    before `min_epochs` (validation loss on RC aggregates is not monotonic: it rises for a
    few dozen epochs before it falls below its early value). The weights of the epoch
    with the best validation loss are kept.
    `batch_invariant` runs inference's dense layers in fixed-shape row tiles (see
    `TiledHead`) so that batched and one-by-one rollouts agree exactly; at 250 px a
    single-row inference would then cost a 16-row product of 160 MB of weights (about
    10 ms on this CPU, over the teleop budget), so the paper preset infers plainly.
    """

    name: str
    resolution: int
    conv_filters: int = 5
    kernel_size: int = 11
    hidden: int = 128
    learning_rate: float = 0.003
    momentum: float = 0.9
    weight_std: float = 0.005
    bias_std: float = 0.01
    batch_size: int = 200
    max_epochs: int = 50
    min_epochs: int = 0
    max_steps: int | None = None
    patience: int = 5
    validation_fraction: float = 0.1
    input_scale: float = 1.0
    batch_invariant: bool = True
    kind: PolicyKind = "cnn"

    def __post_init__(self) -> None:
        if self.resolution < 8:
            raise ValueError(f"resolution must be ≥ 8 px, got {self.resolution}")
        if self.kernel_size % 2 != 1:
            raise ValueError("kernel_size must be odd for 'same' padding")
        if not 0.0 <= self.validation_fraction < 1.0:
            raise ValueError("validation_fraction must be in [0, 1)")
        if self.batch_size < 1 or self.max_epochs < 1 or self.patience < 1:
            raise ValueError("batch_size, max_epochs and patience must be ≥ 1")
        if not 0 <= self.min_epochs <= self.max_epochs:
            raise ValueError("min_epochs must be in [0, max_epochs]")

    def architecture(self) -> dict[str, Any]:
        """The fields that decide the network's shape (what a state dict must match)."""
        return {
            "kind": self.kind,
            "resolution": self.resolution,
            "conv_filters": self.conv_filters,
            "kernel_size": self.kernel_size,
            "hidden": self.hidden,
            "input_scale": self.input_scale,
        }

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class LinearConfig:
    """Ridge regression from average-pooled pixels (plus a bias) to the two controls."""

    name: str
    resolution: int
    feature_resolution: int = 16
    ridge: float = 1e-3
    validation_fraction: float = 0.0
    kind: PolicyKind = "linear"

    def __post_init__(self) -> None:
        if self.resolution % self.feature_resolution != 0:
            raise ValueError(
                f"feature_resolution {self.feature_resolution} must divide "
                f"resolution {self.resolution}"
            )
        if self.ridge < 0:
            raise ValueError("ridge must be ≥ 0")

    def architecture(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "resolution": self.resolution,
            "feature_resolution": self.feature_resolution,
        }

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PolicyConfig = CnnConfig | LinearConfig

_REGISTRY: dict[str, PolicyConfig] = {}


ConfigT = TypeVar("ConfigT", CnnConfig, LinearConfig)


def register_preset(config: ConfigT) -> ConfigT:
    """Make `config` reachable by its name (CLI options, saved policies, the study engine)."""
    if config.name in _REGISTRY and _REGISTRY[config.name] != config:
        raise ValueError(f"a different preset is already registered as {config.name!r}")
    _REGISTRY[config.name] = config
    return config


def get_preset(name: str) -> PolicyConfig:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown policy preset {name!r}; known: {sorted(_REGISTRY)}") from None


def preset_names() -> list[str]:
    return sorted(_REGISTRY)


def config_from_dict(data: dict[str, Any]) -> PolicyConfig:
    """Rebuild a config saved with `to_dict` (unknown fields fail loudly)."""
    kind = data.get("kind")
    if kind == "cnn":
        return CnnConfig(**data)
    if kind == "linear":
        return LinearConfig(**data)
    raise ValueError(f"unknown policy kind {kind!r}")


PAPER_RESOLUTION = 250

PAPER = register_preset(
    CnnConfig(
        name="paper",
        resolution=PAPER_RESOLUTION,
        max_epochs=50,
        min_epochs=25,
        patience=5,
        batch_invariant=False,
    )
)

FAST_PRESET_NOTES = """\
fast: the paper's net6 at 32x32 input instead of 250x250, chosen by measurement on the
project's 2-core CPU (60 scripted demos stopped at success, ~1 550 frames).
  SGD step on a minibatch of 200, 2 threads, quiet machine: 32 px 15 ms, 48 px 90 ms,
  64 px 113 ms, 96 px 266 ms (250 px: ~5.5 s, the paper preset's bench).
  60-demo policy, 1 torch thread, machine shared with other work:
    32 px, 100 epochs:  26-29 s to train; held-out success 0.97 / 0.70 (seeds 0 / 1);
                        evaluation of the 30 held-out states 1.3 s;
    48 px, 100 epochs:  129 s to train (loaded machine); success 0.87;
    48 px, early-stopped at 14 epochs: 8 s; success 0.87;
    64 px, early-stopped at 15 epochs: 29 s; success 0.90; evaluation 4.7 s - over the
                        3 s budget, as the convolution's cost grows with the pixels;
    32 px, the paper's unscaled {0, 1} input, 40 epochs: 33 s; success 0.80.
  Resolution buys little here: the task's cue (where the pile and the tip are) survives
  32 px, and the policies' error is dominated by the supervisor's discrete choice of which
  object to push. (For scale: on this world a constant full-speed forward push already
  singulates 27 of the 30 held-out piles; a random policy none.)
Deviations from the paper: (1) 32 px; (2) the binary input is scaled by 250/32 so that
the activations entering the dense layer have the size they have at 250 px under the
paper's N(0, 0.005) initialisation (without it SGD at lr 0.003 barely moves in the first
hundreds of steps at small resolution: on a synthetic task 300 steps left the loss at
the constant predictor's, against 1 % of it with the scaling); (3) 50 to 100 epochs,
stopping after 20 without improvement on a 10 % trajectory-level validation split and
keeping the best epoch's weights (the original trained a fixed number of iterations).
Without the 50-epoch floor, patience alone stopped an RC policy (supervisor 0, 40 demos)
at epoch 25, in the rise of its non-monotonic validation loss: 0.10 success, against 0.53
when trained through to its best epoch (53). Everything else - 5 11x11 filters, FC 128,
tanh, 0.5*MSE, SGD lr 0.003 momentum 0.9, minibatch 200, N(0, 0.005) / N(0, 0.01)
initialisation - is the paper's.
"""

FAST = register_preset(
    CnnConfig(
        name="fast",
        resolution=32,
        input_scale=PAPER_RESOLUTION / 32,
        max_epochs=100,
        min_epochs=50,
        patience=20,
    )
)

LINEAR = register_preset(LinearConfig(name="linear", resolution=32, feature_resolution=16))
