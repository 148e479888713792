# @package _global_
# Table 6 arm 'resnet50_random': resnet50 on events input, random init.
defaults:
  - override /model: resnet50
  - override /modality: events
  - override /init: random

arm:
  name: resnet50_random
