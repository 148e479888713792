# @package _global_
defaults:
  - override /model: resnet50
  - override /modality: events
  - override /init: imagenet  # no fallback: without the weights this row says so (resnet50_random is that run)

arm:
  name: resnet50_imagenet
