"""Steering regressors: ResNet18/50 (the paper's networks), a two-stem late-fusion ResNet (ours), PilotNet and
CNN-LSTM (the Table 6 baselines)."""

from evsteer.models.cnn_lstm import CNNLSTM
from evsteer.models.late_fusion import LateFusionResNet
from evsteer.models.pilotnet import PilotNet
from evsteer.models.resnet import ImageNetWeightsError, SteeringResNet, load_imagenet_state_dict

__all__ = [
    "CNNLSTM",
    "ImageNetWeightsError",
    "LateFusionResNet",
    "PilotNet",
    "SteeringResNet",
    "load_imagenet_state_dict",
]
