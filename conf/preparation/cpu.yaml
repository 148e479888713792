# Our choices for the cpu preset's small budget, on top of the paper's protocol (results/README.md says why).
defaults:
  - paper
  - _self_

name: cpu
event_scaling: log             # log(1 + count) / log(1 + clip): the few events of thin edges stay visible
split:
  val_fraction: 0.25           # a quarter of the 40 s training sequences: with 10% a few flat sequences made the
                               # whole validation split (steering std 2 deg against 38 deg in training)
augment:
  mirror: 0.5                  # half the training samples served left-right mirrored, angle negated: ResNet18 on
                               # day_sun, seeds 0-2, validation EVA 0.49 +- 0.04 against 0.16 +- 0.07 on events
                               # (50 ms), 0.23 +- 0.08 against 0.23 +- 0.10 on grayscale (results/README.md)
