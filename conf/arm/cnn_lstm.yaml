# @package _global_
defaults:
  - override /model: cnn_lstm
  - override /modality: grayscale
  - override /init: random

arm:
  name: cnn_lstm
