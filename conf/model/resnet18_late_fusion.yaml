# Late APS + DVS fusion (ours, not the paper's): two ResNet18 trunks, one on the event channels of modality=fusion
# and one on its frame (the last channel), their pooled features concatenated -> FC 256 -> ReLU -> FC 1.
defaults:
  - /schema/model@_here_  # types and ranges: evsteer/schema.py
  - _self_

name: resnet18_late_fusion
imagenet: true              # accepts init=imagenet: each trunk's first filters averaged to its own channels
min_input_px: null          # any input size
sequence_length: null       # one window per sample
net:
  _target_: evsteer.models.LateFusionResNet
  arch: resnet18
  hidden: 256
  modality: ${modality._target_}  # refused unless it is the fusion input
  zero_init_residual: true   # as model=resnet18
