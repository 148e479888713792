"""The paper's networks (Section 3.2.2): torchvision ResNet18/50 convolutional layers -> global average pooling
-> FC (256 / 1024) -> ReLU -> FC(1), with the ImageNet initialisation of footnote 3.

Open choices, as made here: torchvision's ResNets (the released code's ResNet18 is a custom pre-activation network
with dropout 0.5 before the last FC; its ResNet50 has no dropout), torchvision's ``IMAGENET1K_V1`` weights (the
original ImageNet training, closest to the Keras weights the authors used), and no rescaling of the averaged
first-layer filters.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
import torchvision
from torch import nn

ARCHS = {"resnet18": "ResNet18_Weights", "resnet50": "ResNet50_Weights"}


class ImageNetWeightsError(RuntimeError):
    """ImageNet weights were asked for but cannot be obtained; the message says how to provide them."""


def load_imagenet_state_dict(
    arch: str, weights_path: str | os.PathLike | None = None, weights: str = "IMAGENET1K_V1"
) -> dict[str, torch.Tensor]:
    """The ImageNet state dict of a torchvision ResNet: from ``weights_path`` if given, else torchvision's weights
    API (download or the ``$TORCH_HOME`` cache)."""
    if arch not in ARCHS:
        raise ValueError(f"unknown ResNet '{arch}' (choose from {', '.join(ARCHS)})")
    if weights_path is not None:
        path = Path(weights_path)
        if not path.is_file():
            raise ImageNetWeightsError(f"{path}: init.weights_path names no file")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise ImageNetWeightsError(f"{path}: not a torch state dict ({exc})") from None
        if not isinstance(state, dict) or "conv1.weight" not in state:
            raise ImageNetWeightsError(f"{path}: not a torchvision {arch} state dict (no 'conv1.weight')")
        return state
    enum = getattr(torchvision.models, ARCHS[arch])[weights]
    try:
        return enum.get_state_dict(progress=False)
    except Exception as exc:
        cache = Path(torch.hub.get_dir()) / "checkpoints" / Path(enum.url).name
        raise ImageNetWeightsError(
            f"ImageNet weights for {arch} are unavailable ({type(exc).__name__}: {exc}). Provide them in one of "
            f"three ways: run where {enum.url} can be downloaded; copy that file to {cache} (the torchvision cache, "
            f"set by $TORCH_HOME); or pass init.weights_path=/path/to/{Path(enum.url).name}. Or train with "
            f"init=random."
        ) from None


def adapt_first_conv(weight: torch.Tensor, in_channels: int) -> torch.Tensor:
    """Footnote 3: average the first-layer filters over the colour channels, duplicate to ``in_channels``."""
    return weight.mean(dim=1, keepdim=True).repeat(1, in_channels, 1, 1)


class SteeringResNet(nn.Module):
    """A torchvision ResNet trunk with the paper's regression head; returns one angle per sample, shape (n,)."""

    def __init__(
        self,
        arch: str,
        hidden: int,
        input_shape: tuple[int, int, int],
        imagenet_state: dict[str, torch.Tensor] | None = None,
        zero_init_residual: bool = False,
    ) -> None:
        super().__init__()
        if arch not in ARCHS:
            raise ValueError(f"unknown ResNet '{arch}' (choose from {', '.join(ARCHS)})")
        in_channels = input_shape[0]
        net = getattr(torchvision.models, arch)(weights=None, zero_init_residual=zero_init_residual)
        width = net.fc.in_features
        net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
        net.fc = nn.Identity()
        if imagenet_state is not None:
            state = {k: v for k, v in imagenet_state.items() if not k.startswith("fc.")}
            state["conv1.weight"] = adapt_first_conv(state["conv1.weight"], in_channels)
            net.load_state_dict(state, strict=True)
        self.features = net
        self.head = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x)).squeeze(-1)
