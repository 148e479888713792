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

from evsteer.errors import UserError

ARCHS = {"resnet18": "ResNet18_Weights", "resnet50": "ResNet50_Weights"}


class ImageNetWeightsError(UserError, RuntimeError):
    """ImageNet weights were asked for but cannot be obtained: ``problem`` says why, ``remedy`` how to provide them."""

    def __init__(self, arch: str, problem: str, remedy: str) -> None:
        super().__init__(f"no ImageNet weights for {arch} ({problem}). {remedy}; or train with init=random")
        self.arch, self.problem, self.remedy = arch, problem, remedy

    def fallback_warning(self) -> str:
        """The one line a run prints when it trains from random init instead: what fell back, and the way out."""
        return (
            f"no ImageNet weights for {self.arch} ({self.problem}): init=imagenet trains from RANDOM init instead "
            f"(init.fallback=random). {self.remedy}"
        )


def _one_line(exc: Exception) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())


def _remedy(url: str) -> str:
    name = Path(url).name
    cache = Path(torch.hub.get_dir()) / "checkpoints"
    return (
        f"To use them, pass init.weights_path=/path/{name}, or put {name} (from {url}) in {cache} (torchvision's "
        f"cache, $TORCH_HOME/hub/checkpoints)"
    )


def load_imagenet_state_dict(
    arch: str, weights_path: str | os.PathLike | None = None, weights: str = "IMAGENET1K_V1"
) -> dict[str, torch.Tensor]:
    """The ImageNet state dict of a torchvision ResNet: from ``weights_path`` if given, else torchvision's weights
    API (download or the ``$TORCH_HOME`` cache)."""
    if arch not in ARCHS:
        raise ValueError(f"unknown ResNet '{arch}' (choose from {', '.join(ARCHS)})")
    enum = getattr(torchvision.models, ARCHS[arch])[weights]
    remedy = _remedy(enum.url)
    if weights_path is not None:
        path = Path(weights_path)
        if not path.is_file():
            raise ImageNetWeightsError(arch, f"{path}: init.weights_path names no file", remedy)
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise ImageNetWeightsError(arch, f"{path}: not a torch state dict ({_one_line(exc)})", remedy) from None
        if not isinstance(state, dict) or "conv1.weight" not in state:
            raise ImageNetWeightsError(arch, f"{path}: not a torchvision {arch} state dict (no 'conv1.weight')", remedy)
        return state
    try:
        return enum.get_state_dict(progress=False)
    except Exception as exc:
        raise ImageNetWeightsError(arch, f"{enum.url} could not be had: {_one_line(exc)}", remedy) from None


def adapt_first_conv(weight: torch.Tensor, in_channels: int) -> torch.Tensor:
    """Footnote 3: average the first-layer filters over the colour channels, duplicate to ``in_channels``."""
    return weight.mean(dim=1, keepdim=True).repeat(1, in_channels, 1, 1)


def resnet_trunk(
    arch: str, in_channels: int, imagenet_state: dict[str, torch.Tensor] | None, zero_init_residual: bool
) -> tuple[nn.Module, int]:
    """A torchvision ResNet's convolutional layers and global average pooling for ``in_channels`` inputs, ImageNet
    weights loaded (footnote 3) if given; with the width of its pooled features."""
    if arch not in ARCHS:
        raise ValueError(f"unknown ResNet '{arch}' (choose from {', '.join(ARCHS)})")
    net = getattr(torchvision.models, arch)(weights=None, zero_init_residual=zero_init_residual)
    width = net.fc.in_features
    net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
    net.fc = nn.Identity()
    if imagenet_state is not None:
        state = {k: v for k, v in imagenet_state.items() if not k.startswith("fc.")}
        state["conv1.weight"] = adapt_first_conv(state["conv1.weight"], in_channels)
        net.load_state_dict(state, strict=True)
    return net, width


def steering_head(width: int, hidden: int) -> nn.Sequential:
    """The paper's regression head: FC ``hidden`` -> ReLU -> FC 1."""
    return nn.Sequential(nn.Linear(width, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 1))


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
        self.features, width = resnet_trunk(arch, input_shape[0], imagenet_state, zero_init_residual)
        self.head = steering_head(width, hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x)).squeeze(-1)
