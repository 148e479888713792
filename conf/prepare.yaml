# evsteer-prepare: turn a dataset into cached samples for one modality and integration time.
defaults:
  - _self_
  - paths: default
  - dataset: synthetic
  - subset: all
  - modality: events
  - preparation: paper
