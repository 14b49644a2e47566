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

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """`images`: uint8 or float (B, R, R) binary images with values in {0, 1}."""
        x = images.to(self.conv.weight.dtype).unsqueeze(1)
        if self.input_scale != 1.0:
            x = x * self.input_scale
        h = torch.relu(self.conv(x))
        h = torch.relu(self.fc(h.flatten(1)))
        return torch.tanh(self.out(h))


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
