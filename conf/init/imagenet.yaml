# ImageNet init (paper, footnote 3): first conv filters averaged over RGB and duplicated to the input channels.
# Weights from torchvision (download or $TORCH_HOME cache) or from a local state dict: init.weights_path=/path.pth
defaults:
  - /schema/init@_here_  # types and ranges: evsteer/schema.py
  - _self_

name: imagenet
pretrained: true
weights: IMAGENET1K_V1
weights_path: null
fallback: null              # random: train from random init where ImageNet weights cannot be had (tables)
