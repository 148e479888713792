# @package _global_
# Table 3 (Maqueda et al. 2018): results for the day_sun subset, architecture x input (events at T = 50 ms).
# Run it with `evsteer-reproduce table3` (or `evsteer-train table=table3`); any override passes through.
defaults:
  - override /subset: day_sun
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
  name: table3
  sweep_id: table3-${basename:${hydra:sweep.dir}}  # one id per multirun; evsteer-reproduce sets its own
  title: Results for the day_sun subset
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
  paper:  # [EVA, RMSE in degrees] per row and column, from the paper's Table 3
    resnet18: {grayscale: [0.125, 20.07], diff: [0.729, 11.53], events: [0.742, 10.87]}
    resnet50: {grayscale: [0.383, 16.85], diff: [0.802, 9.62], events: [0.805, 9.47]}
