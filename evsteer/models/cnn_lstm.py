"""CNN-LSTM after Xu et al. 2017 ("End-to-end Learning of Driving Models from Large-scale Video Datasets"), without
the segmentation loss: the second Table 6 baseline.

Each of ``L`` consecutive windows goes through a shared per-frame CNN encoder; an LSTM runs over the ``L`` feature
vectors and a linear layer regresses the angle of the last step (the sample's own window). Open choices, as made here:
the encoder is PilotNet's convolutional trunk, with its batch normalisation (``batch_norm``; without it the cpu
recipe's 150 steps left validation EVA at epoch 6 at 0.00-0.13 on day, against 0.41-0.60 with it), followed by global
average pooling (Xu et al. use a dilated AlexNet-style FCN pretrained on ImageNet, which has no grayscale
counterpart); one LSTM layer of 64 units (``model.net.hidden_size``); the sequence length is a data choice
(``model.sequence_length``, 5 windows by default).
"""

from __future__ import annotations

import torch
from torch import nn

from evsteer.models.pilotnet import CONV_LAYERS, conv_trunk, trunk_output_size


class CNNLSTM(nn.Module):
    """Input (n, L, C, H, W) -> one angle per sequence, shape (n,)."""

    def __init__(self, input_shape: tuple[int, int, int], hidden_size: int = 64, batch_norm: bool = True) -> None:
        super().__init__()
        channels, height, width = input_shape
        trunk_output_size(height, width)
        self.encoder = nn.Sequential(conv_trunk(channels, batch_norm), nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.lstm = nn.LSTM(CONV_LAYERS[-1][0], hidden_size, batch_first=True)
        self.head = nn.Linear(hidden_size, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, length = x.shape[:2]
        features = self.encoder(x.flatten(0, 1)).view(n, length, -1)
        out, _ = self.lstm(features)
        return self.head(out[:, -1]).squeeze(-1)
