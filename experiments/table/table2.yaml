# @package _global_
# Table 2 (Maqueda et al. 2018): the day subset, architecture x input (the grid is _subset_grid.yaml).
defaults:
  - _subset_grid
  - _self_
  - override /subset: day

table:
  name: table2
  title: Results for the day subset
  paper:  # [EVA, RMSE in degrees] from the paper's Table 2
    resnet18: {grayscale: [0.047, 4.57], diff: [0.329, 3.65], events: [0.551, 2.99]}
    resnet50: {grayscale: [0.449, 3.31], diff: [0.653, 2.62], events: [0.728, 2.33]}
