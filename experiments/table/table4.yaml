# @package _global_
# Table 4 (Maqueda et al. 2018): the evening subset, architecture x input (the grid is _subset_grid.yaml).
defaults:
  - _subset_grid
  - _self_
  - override /subset: evening

table:
  name: table4
  title: Results for the evening subset
  paper:  # [EVA, RMSE in degrees] from the paper's Table 4
    resnet18: {grayscale: [0.172, 7.23], diff: [0.183, 7.19], events: [0.518, 5.45]}
    resnet50: {grayscale: [0.360, 6.37], diff: [0.418, 6.07], events: [0.602, 5.01]}
