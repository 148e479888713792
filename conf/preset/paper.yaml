# @package _global_
# The full protocol on a GPU: full-resolution input as prepared by the paper preparation, the released code's
# schedule (batch 32, 100 epochs of at most 2000 steps, Adam 1e-4 with inverse-time decay).
defaults:
  - override /trainer: gpu

data:
  num_workers: 4
