# @package _global_
# A column of the fusion study (experiments/table/fusion.yaml): ResNet18 on the event counts.
defaults:
  - override /model: resnet18
  - override /modality: events

arm:
  name: fusion_events
