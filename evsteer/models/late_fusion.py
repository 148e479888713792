"""Late APS + DVS fusion: one ResNet trunk for the event channels, another for the frame channel, their pooled
features concatenated into the paper's head. Early fusion needs no model of its own: one ResNet on the stacked
channels of ``modality=fusion``."""

from __future__ import annotations

import torch
from hydra.utils import get_class
from torch import nn

from evsteer.data.representations import Fusion
from evsteer.errors import UserError
from evsteer.models.resnet import resnet_trunk, steering_head

FRAME_CHANNELS = 1  # the fused input's last channel: the grayscale frame


class LateFusionInputError(UserError, ValueError):
    """The two-stem network was given an input that is not a fusion of events and frames."""


class LateFusionResNet(nn.Module):
    """Two ResNet trunks, events (all channels but the last) and frame (the last); returns one angle per sample."""

    def __init__(
        self,
        arch: str,
        hidden: int,
        input_shape: tuple[int, int, int],
        modality: str,
        imagenet_state: dict[str, torch.Tensor] | None = None,
        zero_init_residual: bool = False,
    ) -> None:
        super().__init__()
        if not issubclass(get_class(modality), Fusion) or input_shape[0] <= FRAME_CHANNELS:
            raise LateFusionInputError(
                f"model=resnet18_late_fusion needs modality=fusion (events and the frame stacked), got "
                f"{modality} with {input_shape[0]} channel(s)"
            )
        self.event_channels = input_shape[0] - FRAME_CHANNELS
        self.event_stem, width = resnet_trunk(arch, self.event_channels, imagenet_state, zero_init_residual)
        self.frame_stem, _ = resnet_trunk(arch, FRAME_CHANNELS, imagenet_state, zero_init_residual)
        self.head = steering_head(2 * width, hidden)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """(n, 2 * width): the event stem's pooled features, then the frame stem's."""
        return torch.cat(
            [self.event_stem(x[:, : self.event_channels]), self.frame_stem(x[:, self.event_channels :])], 1
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x)).squeeze(-1)
