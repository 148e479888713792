# @package _global_
# A study of ours, not one of the paper's tables: APS + DVS fusion on the whole dataset at T = 50 ms, ResNet18
# (ImageNet init where the weights can be had, as Tables 2-5), against the frame and the events alone. Early fusion
# is one ResNet18 on the stacked channels (modality=fusion); late fusion is two ResNet18 trunks, one per input, with
# their pooled features concatenated into one head (model=resnet18_late_fusion). The columns mix model and input,
# which a grid of config groups cannot (late fusion exists for the fused input only), so the sweep runs over `arm`
# as Table 6 does: each conf/arm/fusion_*.yaml overrides a model and an input. For orientation only: Hu et al.
# (ITSC 2020) report EVA 0.88 fused, 0.77 frames, 0.67 events on DDD20, with other data, networks and protocol.
defaults:
  - _table
  - _self_
  - override /subset: all
  - override /init: imagenet

init:
  fallback: random  # where ImageNet weights cannot be had, train from random init and say so in the table

modality:
  window_ms: 50

hydra:
  sweeper:
    params:  # seed first: the sweep trains every column of one seed before the next seed
      seed: 0
      +arm: fusion_grayscale,fusion_events,fusion_early,fusion_late

table:
  name: fusion
  title: APS + DVS fusion on the whole dataset, ResNet18 at 50 ms
  row: resnet18
  column: ${arm.name}
  row_header: Architecture
  rows:
    - {key: resnet18, label: ResNet18}
  columns:
    - {key: fusion_grayscale, label: Grayscale}
    - {key: fusion_events, label: Events}
    - {key: fusion_early, label: Fusion (early)}
    - {key: fusion_late, label: Fusion (late)}
  paper: null  # nothing published for this data: a study
