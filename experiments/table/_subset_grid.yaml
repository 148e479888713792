# @package _global_
# The grid of Tables 2-5 (Maqueda et al. 2018): on one lighting subset, ResNet18 and ResNet50 (ImageNet init) x
# grayscale, grayscale difference and events at T = 50 ms. Each of those tables sets its subset, name, title and
# the paper's numbers.
defaults:
  - _table
  - _self_
  - override /init: imagenet

init:
  fallback: random  # where ImageNet weights cannot be had, train from random init and say so in the table

modality:
  window_ms: 50

hydra:
  sweeper:
    params:
      model: resnet18,resnet50
      modality: grayscale,diff,events
      seed: 0

table:
  row: ${model.name}
  column: ${modality.name}
  row_header: Architecture
  rows:
    - {key: resnet18, label: ResNet18}
    - {key: resnet50, label: ResNet50}
  columns:
    - {key: grayscale, label: Grayscale}
    - {key: diff, label: Grayscale diff.}
    - {key: events, label: Events}
