# @package _global_
# Table 6 arm 'resnet18': resnet18 on events input, imagenet init.
defaults:
  - override /model: resnet18
  - override /modality: events
  - override /init: imagenet

arm:
  name: resnet18

init:
  fallback: random  # where ImageNet weights cannot be had, train from random init and say so in the table
