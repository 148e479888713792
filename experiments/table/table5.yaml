# @package _global_
# Table 5 (Maqueda et al. 2018): the night subset, architecture x input (the grid is _subset_grid.yaml).
defaults:
  - _subset_grid
  - _self_
  - override /subset: night

table:
  name: table5
  title: Results for the night subset
  paper:  # [EVA, RMSE in degrees] from the paper's Table 5
    resnet18: {grayscale: [0.181, 6.96], diff: [0.449, 5.73], events: [0.654, 4.51]}
    resnet50: {grayscale: [0.418, 5.88], diff: [0.621, 4.73], events: [0.753, 3.82]}
