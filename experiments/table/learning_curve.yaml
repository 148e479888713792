# @package _global_
# A study of ours, not one of the paper's tables: test EVA against minutes of day_sun driving in the synthetic
# default, ResNet18 (cpu recipe) on events at T = 50 ms and on grayscale frames. The default's size is chosen where
# this curve flattens (results/learning_curve.md). Each row is a number of the default's 2-minute recordings; a
# smaller size reads the first recordings of a larger one, so the sizes are nested.
defaults:
  - _table
  - _self_
  - override /subset: day_sun
  - override /model: resnet18
  - override /init: imagenet

init:
  fallback: random  # as in Tables 2-5

modality:
  window_ms: 50

hydra:
  sweeper:
    params:
      dataset.sizes.default.recordings_per_subset: 2,4,6,8
      modality: events,grayscale
      seed: 0

table:
  name: learning_curve
  title: ResNet18 on day_sun against minutes of driving
  row: ${dataset.sizes.default.recordings_per_subset}
  column: ${modality.name}
  row_header: Driving per subset
  rows:  # a label starts with the minutes the figure plots
    - {key: "2", label: 4 min}
    - {key: "4", label: 8 min}
    - {key: "6", label: 12 min}
    - {key: "8", label: 16 min}
  columns:
    - {key: events, label: Events}
    - {key: grayscale, label: Grayscale}
  paper: null  # nothing published: a study
