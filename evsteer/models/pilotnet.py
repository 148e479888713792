"""PilotNet (Bojarski et al. 2016, "End to End Learning for Self-Driving Cars"), the first Table 6 baseline.

Five convolutions (24, 36, 48 filters of 5x5 at stride 2; 64, 64 of 3x3 at stride 1, no padding, ReLU) and fully
connected layers 100 -> 50 -> 10 -> 1. Open choices, as made here: the input is our grayscale frame (1 channel)
instead of the original 66 x 200 YUV image, so the first FC layer's width follows the input size (1152 at 66 x 200,
drawn as 1164 in the paper); ReLU after every hidden layer; batch normalisation after each convolution
(``batch_norm``, on by default; Bojarski et al. have a fixed input normalisation layer instead). Without it the cpu
recipe's 150 Adam steps left the network near a constant output (validation EVA at epoch 6 0.02-0.09 on day, seeds
0-1, against 0.57-0.59 with it; results/README.md). The unpadded convolutions need an input of at least 61 x 61
pixels.
"""

from __future__ import annotations

import torch
from torch import nn

CONV_LAYERS = ((24, 5, 2), (36, 5, 2), (48, 5, 2), (64, 3, 1), (64, 3, 1))
FC_WIDTHS = (100, 50, 10)


def conv_trunk(in_channels: int, batch_norm: bool = True) -> nn.Sequential:
    """PilotNet's five convolutional layers, each followed by batch normalisation (if ``batch_norm``) and ReLU
    (also the CNN-LSTM's frame encoder)."""
    layers: list[nn.Module] = []
    for out_channels, kernel, stride in CONV_LAYERS:
        layers.append(nn.Conv2d(in_channels, out_channels, kernel, stride, bias=not batch_norm))
        if batch_norm:
            layers.append(nn.BatchNorm2d(out_channels))
        layers.append(nn.ReLU(inplace=True))
        in_channels = out_channels
    return nn.Sequential(*layers)


def trunk_output_size(height: int, width: int) -> tuple[int, int]:
    """Spatial size after the unpadded trunk; raises for inputs too small for it."""
    h, w = height, width
    for _, kernel, stride in CONV_LAYERS:
        h, w = (h - kernel) // stride + 1, (w - kernel) // stride + 1
    if h < 1 or w < 1:
        raise ValueError(f"PilotNet's convolutions need an input of at least 61 x 61 pixels, got {height} x {width}")
    return h, w


class PilotNet(nn.Module):
    """PilotNet regressor; returns one angle per sample, shape (n,)."""

    def __init__(self, input_shape: tuple[int, int, int], batch_norm: bool = True) -> None:
        super().__init__()
        channels, height, width = input_shape
        h, w = trunk_output_size(height, width)
        self.features = conv_trunk(channels, batch_norm)
        layers: list[nn.Module] = [nn.Flatten()]
        in_features = CONV_LAYERS[-1][0] * h * w
        for out_features in FC_WIDTHS:
            layers += [nn.Linear(in_features, out_features), nn.ReLU(inplace=True)]
            in_features = out_features
        layers.append(nn.Linear(in_features, 1))
        self.head = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x)).squeeze(-1)
