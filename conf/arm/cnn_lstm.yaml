# @package _global_
# Table 6 arm 'cnn_lstm': cnn_lstm on grayscale input, random init.
defaults:
  - override /model: cnn_lstm
  - override /modality: grayscale
  - override /init: random

arm:
  name: cnn_lstm
