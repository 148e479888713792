# @package _global_
# Table 1 (Maqueda et al. 2018): ResNet50 on day_sun events for integration times T = 10, 25, 50, 100, 200 ms.
defaults:
  - _table
  - _self_
  - override /subset: day_sun
  - override /model: resnet50
  - override /modality: events
  - override /init: imagenet

init:
  fallback: random  # where ImageNet weights cannot be had, train from random init and say so in the table

hydra:
  sweeper:
    params:
      modality.window_ms: 10,25,50,100,200
      seed: 0

table:
  name: table1
  title: ResNet50 on the day_sun subset for different event integration times
  row: ${modality.window_ms}
  column: events
  row_header: Integration time T
  rows:
    - {key: "10", label: 10 ms}
    - {key: "25", label: 25 ms}
    - {key: "50", label: 50 ms}
    - {key: "100", label: 100 ms}
    - {key: "200", label: 200 ms}
  columns:
    - {key: events, label: Events}
  paper:  # [EVA, RMSE in degrees] from the paper's Table 1
    "10": {events: [0.790, 11.53]}
    "25": {events: [0.792, 10.42]}
    "50": {events: [0.805, 9.47]}
    "100": {events: [0.634, 13.43]}
    "200": {events: [0.457, 15.87]}
