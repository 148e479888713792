# Our choices for the cpu preset's small budget, on top of the paper's protocol (results/README.md says why).
defaults:
  - paper
  - _self_

name: cpu
event_scaling: log             # log(1 + count) / log(1 + clip): the few events of thin edges stay visible
