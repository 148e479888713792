# @package _global_
# A column of the fusion study (experiments/table/fusion.yaml): late fusion: a ResNet18 trunk per input, pooled features concatenated.
defaults:
  - override /model: resnet18_late_fusion
  - override /modality: fusion

arm:
  name: fusion_late
