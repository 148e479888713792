# A voxel grid of the events of each window (Zhu et al. 2019): bins temporal bins, bilinear weights in time.
defaults:
  - /schema/modality/voxel@_here_  # types and ranges: evsteer/schema.py
  - _self_

_target_: evsteer.data.representations.VoxelGrid
name: voxel
window_ms: 50
bins: 5             # B temporal bins over each window: B channels (signed) or 2B (split)
polarity: signed    # signed: ON +1, OFF -1 in one set of bins (0.5 = no events); split: ON bins, then OFF bins
percentile: 99.98   # clip at this percentile of the non-zero |values| of a sample of training windows
