# @package _global_
# A column of the fusion study (experiments/table/fusion.yaml): ResNet18 on the latest APS frame.
defaults:
  - override /model: resnet18
  - override /modality: grayscale

arm:
  name: fusion_grayscale
