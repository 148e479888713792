# @package _global_
# Table 5 (Maqueda et al. 2018): results for the night subset, architecture x input (events at T = 50 ms).
# Run it with `evsteer-reproduce table5` (or `evsteer-train table=table5`); any override passes through.
defaults:
  - override /subset: night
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
  name: table5
  sweep_id: table5-${basename:${hydra:sweep.dir}}  # one id per multirun; evsteer-reproduce sets its own
  title: Results for the night subset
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
  paper:  # [EVA, RMSE in degrees] per row and column, from the paper's Table 5
    resnet18: {grayscale: [0.181, 6.96], diff: [0.449, 5.73], events: [0.654, 4.51]}
    resnet50: {grayscale: [0.418, 5.88], diff: [0.621, 4.73], events: [0.753, 3.82]}
