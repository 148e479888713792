# Random init (PyTorch defaults): the paper's ablation, and the only choice for PilotNet and CNN-LSTM.
defaults:
  - /schema/init@_here_  # types and ranges: evsteer/schema.py
  - _self_

name: random
pretrained: false
weights: null
weights_path: null
fallback: null              # random: train from random init where ImageNet weights cannot be had (tables)
