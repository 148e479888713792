# @package _global_
defaults:
  - override /model: resnet50
  - override /modality: events
  - override /init: random

arm:
  name: resnet50_random
