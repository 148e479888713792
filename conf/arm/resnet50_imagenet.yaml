# @package _global_
# Table 6 arm 'resnet50_imagenet': resnet50 on events input, imagenet init.
defaults:
  - override /model: resnet50
  - override /modality: events
  - override /init: imagenet

arm:
  name: resnet50_imagenet
