# @package _global_
defaults:
  - override /model: resnet18
  - override /modality: events
  - override /init: imagenet

arm:
  name: resnet18

init:
  fallback: random  # no random-init ResNet18 row: train from random init where ImageNet weights cannot be had
