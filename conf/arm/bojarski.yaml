# @package _global_
defaults:
  - override /model: pilotnet
  - override /modality: grayscale
  - override /init: random

arm:
  name: bojarski
