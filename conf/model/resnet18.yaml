# ResNet18 conv layers -> global average pooling -> FC 256 -> ReLU -> FC 1 (paper, Section 3.2.2).
defaults:
  - /schema/model@_here_  # types and ranges: evsteer/schema.py
  - _self_

name: resnet18
imagenet: true              # accepts init=imagenet
min_input_px: null          # any input size
sequence_length: null       # one window per sample
net:
  _target_: evsteer.models.SteeringResNet
  arch: resnet18
  hidden: 256
  zero_init_residual: true   # open: from random init, each residual block starts as the identity (Goyal et al. 2017)
