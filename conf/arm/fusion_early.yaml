# @package _global_
# A column of the fusion study (experiments/table/fusion.yaml): early fusion: one ResNet18 on the event channels stacked with the frame.
defaults:
  - override /model: resnet18
  - override /modality: fusion

arm:
  name: fusion_early
