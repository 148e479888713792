# The protocol of Hu et al., ITSC 2020 (DDD20; duguyue100/ddd20-itsc20, scripts/ddd17_data_processor.py and spiker's
# ddd17.prepare_train_data), as far as this pipeline expresses it; use with dataset=ddd20 (their 30 recordings, frame
# cuts and rotation). The README's "The DDD20 protocol" section lists where it differs.
defaults:
  - paper
  - _self_

name: ddd20
crop: null                     # the whole 260 x 346 frame ...
output_size: [128, 172]        # ... resized to 128 x 172 (theirs: scipy imresize; ours: counts summed, frames averaged)
label_offset_us: 0             # the steering of the same 50 ms bin: the label at the window's end, no look-ahead
label_offset_windows: null
split:
  mode: fraction               # per recording, after the frame cuts: the first 70% trains, the last 30% tests
  train_fraction: 0.7
  guard_s: 0                   # theirs: none
  val_fraction: 0.1            # ours: the last 10% of each training portion validates (they chose the checkpoint
                               # on the test set; we never do)
filters:
  train:
    min_speed_kmh: 15          # theirs: speed > 15 km/h in training; the test keeps every speed
    small_angle_deg: 5         # theirs: keeps 0.3 x (the share of |angle| < 5 deg) of those samples; ours: a fixed
    small_angle_keep: 0.3      # share, the paper's 30%
