"""The paper's policy network (vision-amt `net6`) in torch.

binary image → conv 11×11, 5 filters, stride 1, 'same' padding, ReLU (no pooling)
→ fully connected 128, ReLU → 2 outputs, tanh (normalised rotation, extension).
"""

from __future__ import annotations

import torch
from torch import nn

from lfd_study.learning.presets import CnnConfig


class Net6(nn.Module):
    """One convolution and two dense layers; small on purpose (the paper's choice)."""

    def __init__(self, config: CnnConfig) -> None:
        super().__init__()
        self.input_scale = config.input_scale
        self.conv = nn.Conv2d(
            1, config.conv_filters, config.kernel_size, stride=1, padding=config.kernel_size // 2
        )
        flat = config.conv_filters * config.resolution * config.resolution
        self.fc = nn.Linear(flat, config.hidden)
        self.out = nn.Linear(config.hidden, 2)

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """The flattened convolution activations (B, filters·R·R)."""
        x = images.to(self.conv.weight.dtype).unsqueeze(1)
        if self.input_scale != 1.0:
            x = x * self.input_scale
        return torch.relu(self.conv(x)).flatten(1)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """`images`: uint8 or float (B, R, R) binary images with values in {0, 1}."""
        h = torch.relu(self.fc(self.features(images)))
        return torch.tanh(self.out(h))


class Float64Head:
    """The dense layers of a trained `Net6` in float64, for batch-invariant inference.

    BLAS picks other kernels (other summation orders) for other batch sizes, so in float32
    a row of a batch differs from the same image alone in the last bits, and the physics
    amplifies that. The convolution is computed image by image; the dense layers in
    float64 differ across batch sizes by ~1e-13, which rounding to float32 erases (except
    with probability ~1e-6 per value). So a policy's control does not depend on which
    other states were in the batch, and batched rollouts equal one-by-one rollouts.
    """

    def __init__(self, net: Net6) -> None:
        assert net.fc.bias is not None
        assert net.out.bias is not None
        self.net = net
        self.fc_weight = net.fc.weight.detach().double().T.contiguous()
        self.fc_bias = net.fc.bias.detach().double()
        self.out_weight = net.out.weight.detach().double().T.contiguous()
        self.out_bias = net.out.bias.detach().double()

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        h = self.net.features(images).double()
        z = torch.relu(torch.addmm(self.fc_bias, h, self.fc_weight))
        return torch.tanh(torch.addmm(self.out_bias, z, self.out_weight)).float()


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
