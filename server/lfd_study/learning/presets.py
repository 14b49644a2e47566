"""Policy configurations, one frozen dataclass per policy kind, registered by name.

A preset fixes everything that decides what a trained policy *is* (architecture, input
resolution, optimiser, stopping rule), so that a saved policy can be checked against the
preset it claims to come from. Two CNN presets matter:

- `paper`: the study's network exactly as published (vision-amt `net6`, 250×250 input,
  SGD lr 0.003 momentum 0.9, N(0, 0.005) weights, minibatch 200). It is meant for a GPU:
  on this project's 2-core CPU one 60-demo policy takes ~25 minutes (bench_learning,
  extrapolated). The paper does not say how long it trained; its fixed 50 epochs, last
  weights kept (as `fast`, for the reasons in `FAST_PRESET_NOTES`), are ours, as is its
  plain (not batch-invariant) inference (see `batch_invariant`). On a GPU worker
  (`lfd-study worker --device cuda`) it trains unchanged: the published minibatch of 200
  is 50 MB of float32 images at 250 px, which any GPU holds, so there is no reason to
  change it (a larger batch would change the recipe); cuDNN runs its deterministic
  kernels (`training.resolve_device`), and evaluation batches all 30 held-out worlds.
  Inference stays plain because the web servers that roll the policy out for RC
  labelling are CPUs; tiling it there would cost ~10 ms per step.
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
Selection = Literal["last", "best"]
Head = Literal["mse", "bins"]

#: The paper's Table I: "a held out set of 10 demonstrations from the total 60".
TABLE1_TEST_FRACTION = 10 / 60


@dataclass(frozen=True)
class CnnConfig:
    """The paper's network and its training recipe.

    `input_scale` multiplies the binary {0, 1} image before the convolution; the paper
    feeds {0, 1}. `max_steps` caps SGD steps (the original trained for a fixed number of
    iterations).

    Data splits, by trajectory (consecutive frames are near duplicates):
    - `test_fraction` of the policy's trajectories (10 of 60) are held out of training,
      validation and selection alike: the paper's Table I scores them;
    - `validation_fraction` of the rest are a *monitor* (the loss shown while training);
      nothing is selected or stopped on them.

    Model selection (`selection`) never looks at the policy's own data:
    - `"last"`: train `max_epochs` epochs (or `max_steps`) and keep the last weights;
    - `"best"`: keep the epoch with the lowest loss on a *selection set* the caller passes
      (supervisor demonstrations from separate states), never one before
      `min_restore_epoch`, stopping after `patience` epochs without improvement but never
      before `min_epochs`. Training refuses to run in this mode without a selection set.
    Selecting on a split of the policy's own aggregate was how RC policies got restored
    at epoch 2 (untrained) when the split was a handful of the robot's own rollouts.

    `head`: `"mse"` is the paper's tanh regression under 0.5·MSE; `"bins"` classifies each
    control axis into `bins` equal bins (cross-entropy) and predicts the centre of the
    most probable bin refined by its neighbours, so that it can represent two modes ("back
    off" and "advance") where a regression averages them into a stall.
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
    selection: Selection = "last"
    min_restore_epoch: int = 0
    validation_fraction: float = 0.0
    test_fraction: float = 0.0
    head: Head = "mse"
    bins: int = 21
    input_scale: float = 1.0
    batch_invariant: bool = True
    kind: PolicyKind = "cnn"

    def __post_init__(self) -> None:
        if self.resolution < 8:
            raise ValueError(f"resolution must be ≥ 8 px, got {self.resolution}")
        if self.kernel_size % 2 != 1:
            raise ValueError("kernel_size must be odd for 'same' padding")
        if not 0.0 <= self.validation_fraction < 1.0 or not 0.0 <= self.test_fraction < 1.0:
            raise ValueError("validation_fraction and test_fraction must be in [0, 1)")
        if self.validation_fraction + self.test_fraction >= 1.0:
            raise ValueError("validation and test splits would leave nothing to train on")
        if self.selection not in ("last", "best") or self.head not in ("mse", "bins"):
            raise ValueError(f"unknown selection {self.selection!r} or head {self.head!r}")
        if not 0 <= self.min_restore_epoch <= self.max_epochs:
            raise ValueError("min_restore_epoch must be in [0, max_epochs]")
        if self.head == "bins" and self.bins < 3:
            raise ValueError("a binned head needs at least 3 bins per axis")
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
            "head": self.head,
            "outputs": 2 * self.bins if self.head == "bins" else 2,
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
    test_fraction: float = 0.0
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
        test_fraction=TABLE1_TEST_FRACTION,
        batch_invariant=False,
    )
)

FAST_PRESET_NOTES = """\
fast: the paper's net6 at 32x32 input instead of 250x250, chosen by measurement on the
project's 2-core CPU (60 scripted demos stopped at success, ~1 550 frames).
  SGD step on a minibatch of 200, 2 threads, quiet machine: 32 px 15 ms, 48 px 90 ms,
  64 px 113 ms, 96 px 266 ms (250 px: ~5.5 s, the paper preset's bench).
  Measured on states v1 (a constant push then solved ~0.9 of the piles): 32 px, 100
  epochs, 26-29 s to train, success 0.97 / 0.70 (seeds 0 / 1); 48 px 0.87; 64 px 0.90
  with evaluation 4.7 s, over the 3 s budget. Resolution bought little there.
Training length and model selection, measured on states v2 (1 torch thread, load 4-7;
one noiseless planning supervisor; success on 60 of the 200 benchmark states, which no
policy is ever selected or reported on; loss on 10 supervisor demos from a reserved
stream):
  success at epoch   10    20    30    40    50    60    80    100
  HC, 20 demos      0.42  0.72  0.75  0.52  0.78  0.75  0.70  0.65
  HC, 40 demos      0.68  0.77  0.83  0.82  0.78  0.77  0.85  0.78
  HC, 60 demos      0.58  0.78  0.83  0.85  0.88  0.82  0.78  0.65
  RC, 40 demos      0.30  0.33  0.37  0.30  0.35  0.33  0.30  0.27
  From epoch 30 on HC's success moves within its binomial noise (SE ~0.06), and its loss
  on the reserved supervisor demos is flat (0.051-0.055), so selecting an epoch on them
  buys nothing; RC's collapse is the same at every epoch, so no stopping rule causes or
  cures it. Hence: a fixed 50 epochs and the last weights (`selection="last"`), the same
  in simulation and in a study with people, where no separate supervisor demos exist -
  and half the time of the 100 epochs before. The previous rule (best epoch on a 10 %
  split of the policy's own trajectories, from epoch 1) once restored epoch 2 of an RC
  policy (an untrained net, success 0.00) whose parked-arm rollouts then made up 58 % of
  the next aggregate. `lfd-study ablate` measures the selection variant
  (`selection="best"` on reserved supervisor demos, `min_restore_epoch` 20) beside it.
Table I: 10 of every 60 trajectories (`test_fraction`) are held out of training and
scored as the paper's surrogate loss.
Deviations from the paper: (1) 32 px; (2) the binary input is scaled by 250/32 so that
the activations entering the dense layer have the size they have at 250 px under the
paper's N(0, 0.005) initialisation (without it SGD at lr 0.003 barely moves in the first
hundreds of steps at small resolution: on a synthetic task 300 steps left the loss at
the constant predictor's, against 1 % of it with the scaling); (3) 50 epochs (the
original trained a fixed number of iterations, which the paper does not state).
Everything else - 5 11x11 filters, FC 128, tanh, 0.5*MSE, SGD lr 0.003 momentum 0.9,
minibatch 200, N(0, 0.005) / N(0, 0.01) initialisation - is the paper's.
"""

FAST = register_preset(
    CnnConfig(
        name="fast",
        resolution=32,
        input_scale=PAPER_RESOLUTION / 32,
        max_epochs=50,
        test_fraction=TABLE1_TEST_FRACTION,
    )
)

LINEAR = register_preset(
    LinearConfig(
        name="linear", resolution=32, feature_resolution=16, test_fraction=TABLE1_TEST_FRACTION
    )
)
