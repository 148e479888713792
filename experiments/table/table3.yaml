# @package _global_
# Table 3 (Maqueda et al. 2018): the day_sun subset, architecture x input (the grid is _subset_grid.yaml).
defaults:
  - _subset_grid
  - _self_
  - override /subset: day_sun

table:
  name: table3
  title: Results for the day_sun subset
  paper:  # [EVA, RMSE in degrees] from the paper's Table 3
    resnet18: {grayscale: [0.125, 20.07], diff: [0.729, 11.53], events: [0.742, 10.87]}
    resnet50: {grayscale: [0.383, 16.85], diff: [0.802, 9.62], events: [0.805, 9.47]}
