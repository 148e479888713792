# @package _global_
# Table 4 (Maqueda et al. 2018): results for the evening subset, architecture x input (events at T = 50 ms).
# Run it with `evsteer-reproduce table4` (or `evsteer-train table=table4`); any override passes through.
defaults:
  - override /subset: evening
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
  name: table4
  sweep_id: table4-${basename:${hydra:sweep.dir}}  # one id per multirun; evsteer-reproduce sets its own
  title: Results for the evening subset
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
  paper:  # [EVA, RMSE in degrees] per row and column, from the paper's Table 4
    resnet18: {grayscale: [0.172, 7.23], diff: [0.183, 7.19], events: [0.518, 5.45]}
    resnet50: {grayscale: [0.360, 6.37], diff: [0.418, 6.07], events: [0.602, 5.01]}
