"""The paper's policy network (vision-amt `net6`) in torch.

binary image → conv 11×11, 5 filters, stride 1, 'same' padding, ReLU (no pooling)
→ fully connected 128, ReLU → head.

The paper's head is 2 outputs, tanh (normalised rotation, extension), trained under
0.5·MSE: a regression that can only answer the *mean* of what its labels say in similar
images. Where the supervisor says "back off" in some and "advance" in others, that mean
is a stall. The `bins` head classifies each axis into equal bins over [-1, 1] instead and
answers the most probable bin (refined by the probability mass of its two neighbours), so
it keeps one mode rather than averaging two. Axes are decoded independently.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import torch
from torch import nn

from lfd_study.learning.presets import CnnConfig


class Net6(nn.Module):
    """One convolution and two dense layers; small on purpose (the paper's choice)."""

    def __init__(self, config: CnnConfig) -> None:
        super().__init__()
        self.config = config
        self.input_scale = config.input_scale
        self.conv = nn.Conv2d(
            1, config.conv_filters, config.kernel_size, stride=1, padding=config.kernel_size // 2
        )
        flat = config.conv_filters * config.resolution * config.resolution
        self.fc = nn.Linear(flat, config.hidden)
        self.out = nn.Linear(config.hidden, 2 * config.bins if config.head == "bins" else 2)

    def prepare(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 or float (B, R, R) images → the scaled float (B, 1, R, R) the convolution eats.

        Elementwise, so preparing a whole training set once and indexing it gives the same
        bits as preparing each minibatch: training does it once. Measured on the 60-demo
        set's real 32 px frames (bench_learning, interleaved, load 1.1) it saves ~1 % of
        an SGD step, within noise; a micro-benchmark on random images had suggested 25 %.
        At 250 px the set costs 4x its uint8 size in memory (60 demos: ~430 MB).
        """
        x = images.to(self.conv.weight.dtype).unsqueeze(1)
        if self.input_scale != 1.0:
            x = x * self.input_scale
        return x

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """The flattened convolution activations (B, filters·R·R)."""
        return self.features_prepared(self.prepare(images))

    def features_prepared(self, x: torch.Tensor) -> torch.Tensor:
        """`features` of images already through `prepare`."""
        return torch.relu(self.conv(x)).flatten(1)

    def raw(self, images: torch.Tensor) -> torch.Tensor:
        """The head's pre-activation output: what `training_loss` compares with labels."""
        return self.raw_prepared(self.prepare(images))

    def raw_prepared(self, x: torch.Tensor) -> torch.Tensor:
        """`raw` of images already through `prepare` (the training loop's path)."""
        out: torch.Tensor = self.out(torch.relu(self.fc(self.features_prepared(x))))
        return out

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """`images`: uint8 or float (B, R, R) binary images → normalised controls (B, 2)."""
        return decode(self.config, self.raw(images))


def bin_centres(bins: int, device: torch.device | None = None) -> torch.Tensor:
    """Centres of `bins` equal bins covering [-1, 1] (both ends are centres)."""
    return torch.linspace(-1.0, 1.0, bins, device=device)


def decode(config: CnnConfig, raw: torch.Tensor) -> torch.Tensor:
    """Normalised controls (B, 2) from the head's raw output.

    `bins`: per axis, the probability-weighted mean of the most probable bin and its two
    neighbours, so that a sharp mode decodes to sub-bin precision and two far-apart modes
    are never averaged (the neighbours of the winner are all that is mixed in).
    """
    if config.head == "mse":
        return torch.tanh(raw)
    probs = torch.softmax(raw.reshape(raw.shape[0], 2, config.bins), dim=2)
    centres = bin_centres(config.bins, raw.device)
    window = probs.argmax(dim=2, keepdim=True) + torch.arange(-1, 2, device=raw.device)
    inside = (window >= 0) & (window < config.bins)
    window = window.clamp(0, config.bins - 1)
    mass = probs.gather(2, window) * inside
    return (mass * centres[window]).sum(dim=2) / mass.sum(dim=2)


def training_loss(config: CnnConfig, raw: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The head's training loss: the paper's 0.5·MSE, or per-axis cross-entropy on bins.

    A bin label is the bin nearest the control; the bins are 2/(bins-1) wide, so at 21
    bins a label is quantised by at most 0.05 (0.075° of rotation, 0.5 mm of extension).
    """
    if config.head == "mse":
        return surrogate_loss(torch.tanh(raw), target)
    index = torch.round((target.clamp(-1.0, 1.0) + 1.0) * 0.5 * (config.bins - 1)).long()
    logits = raw.reshape(raw.shape[0], 2, config.bins)
    return nn.functional.cross_entropy(logits.reshape(-1, config.bins), index.reshape(-1))


#: Rows per GEMM tile of `TiledHead`: the best measured throughput for the 20–30 worlds of
#: a batched rollout on this project's CPU (22 µs per row at 30 rows, against 58 µs for
#: the float64 dense layers this replaced), at 0.3 ms for a single row.
TILE_ROWS = 16


def _tiled_addmm(bias: torch.Tensor, x: torch.Tensor, weight_t: torch.Tensor) -> torch.Tensor:
    """`bias + x @ weight_t`, one fixed-shape GEMM per tile of `TILE_ROWS` (zero-padded) rows."""
    rows = x.shape[0]
    tiles = -(-rows // TILE_ROWS)
    padded = x.new_zeros((tiles * TILE_ROWS, x.shape[1]))
    padded[:rows] = x
    out = x.new_empty((tiles * TILE_ROWS, weight_t.shape[1]))
    for k in range(0, tiles * TILE_ROWS, TILE_ROWS):
        torch.addmm(bias, padded[k : k + TILE_ROWS], weight_t, out=out[k : k + TILE_ROWS])
    return out[:rows]


class TiledHead:
    """The dense layers of a trained `Net6`, computed so that each row ignores its batch.

    BLAS picks its kernel, and so the order of every sum, by the shapes of a product. With
    one GEMM per batch a row of a 30-state batch differs in its last bits from the same
    image alone, and the physics amplifies such bits into different rollouts. Here every
    product has the same shape whatever the batch size: the rows are split into zero-padded
    tiles of `TILE_ROWS`, one GEMM per tile. A GEMM's arithmetic depends on its shapes, not
    on the values in it, so a row's output no longer depends on which other states shared
    its batch, and batched rollouts equal one-by-one rollouts (a test checks it bit for
    bit). The convolution is per image already. Inference stays in float32, as trained.
    """

    def __init__(self, net: Net6) -> None:
        assert net.fc.bias is not None
        assert net.out.bias is not None
        self.net = net
        self.fc_weight = net.fc.weight.detach().T.contiguous()
        self.fc_bias = net.fc.bias.detach()
        self.out_weight = net.out.weight.detach().T.contiguous()
        self.out_bias = net.out.bias.detach()

        self._single: Callable[[torch.Tensor], torch.Tensor] | None = None

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        if images.shape[0] == 1 and images.device.type == "cpu":
            return self._one(images)
        return self.eager(images)

    def eager(self, images: torch.Tensor) -> torch.Tensor:
        """The head op by op (any batch, any device): the definition the traced path matches."""
        return _head(self.net, self.fc_bias, self.fc_weight, self.out_bias, self.out_weight, images)

    def _one(self, images: torch.Tensor) -> torch.Tensor:
        """One image on the CPU (a live intervention rollout's step): the same ops, traced.

        Called op by op from Python, the ~30 small ops of one forward pass each release and
        retake the GIL; when a database thread of the web process is running Python at
        that moment, every retake waits up to a switch interval, and one 0.7 ms forward
        pass took 8–15 ms (issue 15's p99 server time per robot step). Traced, the pass is
        one call into the TorchScript interpreter: a test checks that it gives the eager
        path's bits. `torch.jit.trace` is deprecated in favour of torch.compile/export, which
        either compile for seconds or run the graph op by op from Python again.
        """
        if self._single is None:
            example = torch.zeros((1, *images.shape[1:]), dtype=images.dtype)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                self._single = torch.jit.trace(  # type: ignore[no-untyped-call]
                    _Traceable(self), (example,), check_trace=False
                )
        return self._single(images)


class _Traceable(nn.Module):
    """`TiledHead.eager` as a module, so that tracing keeps the weights as parameters."""

    def __init__(self, head: TiledHead) -> None:
        super().__init__()
        self.net = head.net
        self.tensors = nn.ParameterList(
            [
                nn.Parameter(t, requires_grad=False)
                for t in (head.fc_bias, head.fc_weight, head.out_bias, head.out_weight)
            ]
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        fc_bias, fc_weight, out_bias, out_weight = self.tensors
        return _head(self.net, fc_bias, fc_weight, out_bias, out_weight, images)


def _head(
    net: Net6,
    fc_bias: torch.Tensor,
    fc_weight: torch.Tensor,
    out_bias: torch.Tensor,
    out_weight: torch.Tensor,
    images: torch.Tensor,
) -> torch.Tensor:
    z = torch.relu(_tiled_addmm(fc_bias, net.features(images), fc_weight))
    return decode(net.config, _tiled_addmm(out_bias, z, out_weight))


def init_net6(net: Net6, config: CnnConfig, generator: torch.Generator) -> None:
    """The paper's initialisation: weights N(0, 0.005), biases N(0, 0.01)."""
    with torch.no_grad():
        for layer in (net.conv, net.fc, net.out):
            layer.weight.normal_(0.0, config.weight_std, generator=generator)
            assert layer.bias is not None
            layer.bias.normal_(0.0, config.bias_std, generator=generator)


def surrogate_loss(prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The paper's training loss, mean(0.5 (ŷ − y)²) over samples and both outputs."""
    return (0.5 * (prediction - target).square()).mean()
