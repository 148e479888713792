# Random init (PyTorch defaults): the paper's ablation, and the only choice for PilotNet and CNN-LSTM.
name: random
pretrained: false
weights: null
weights_path: null
fallback: null              # random: train from random init where ImageNet weights cannot be had (tables)
