# Our choices for the cpu preset's small budget, on top of the paper's protocol (results/README.md says why).
defaults:
  - paper
  - _self_

name: cpu
event_scaling: log             # log(1 + count) / log(1 + clip): the few events of thin edges stay visible
split:
  val_fraction: 0.25           # a quarter of the 40 s training sequences: with 10% a few flat sequences made the
                               # whole validation split (steering std 2 deg against 38 deg in training)
