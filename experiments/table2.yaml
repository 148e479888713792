# @package _global_
# Table 2 (Maqueda et al. 2018): results for the day subset, architecture x input (events at T = 50 ms).
# Run it with `evsteer-reproduce table2` (or `evsteer-train table=table2`); any override passes through.
defaults:
  - override /subset: day
  - override /init: imagenet

init:
  fallback: random  # where ImageNet weights cannot be had, train from random init and say so in the table

modality:
  window_ms: 50

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model: resnet18,resnet50
      modality: grayscale,diff,events
      seed: 0

table:
  name: table2
  sweep_id: table2-${basename:${hydra:sweep.dir}}  # one id per multirun; evsteer-reproduce sets its own
  title: Results for the day subset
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
  paper:  # [EVA, RMSE in degrees] per row and column, from the paper's Table 2
    resnet18: {grayscale: [0.047, 4.57], diff: [0.329, 3.65], events: [0.551, 2.99]}
    resnet50: {grayscale: [0.449, 3.31], diff: [0.653, 2.62], events: [0.728, 2.33]}
