# The paper's protocol (Sections 3.2.1 and 4.1); the choices it leaves open are marked "open".
defaults:
  - /schema/preparation@_here_  # types and ranges: evsteer/schema.py
  - _self_

name: paper
crop: null                     # open: {top, left, height, width} in sensor pixels; null = the whole 346 x 260 frame
output_size: [130, 173]        # open: (height, width) after the crop; counts are summed, frames area-averaged
label_offset_us: 333333        # steering angle 1/3 s after the end of the window
label_offset_windows: null     # alternative to label_offset_us: a whole number of windows ahead
signals:
  steering: steering_wheel_angle
  speed: vehicle_speed
split:
  mode: alternating            # alternating train_s / test_s sequences; fraction: the first train_fraction of each
  train_fraction: 0.7          # recording trains, the rest tests (Hu et al. 2020, preparation=ddd20)
  train_s: 40                  # alternating 40 s train / 20 s test sequences per recording
  test_s: 20
  guard_s: 0                   # open: drop windows within this many seconds of a train/test boundary, so that no
                               # label (1/3 s ahead) or CNN-LSTM context reaches across it; 0 = the paper
  val_fraction: 0.1            # open: share of the training sequences (whole sequences) used for validation
filters:
  train:                       # training only
    min_speed_kmh: 20
    small_angle_deg: 5
    small_angle_keep: 0.3      # random (seeded) share kept of the samples with |angle| < small_angle_deg
  eval:                        # validation and test keep everything
    min_speed_kmh: null
    small_angle_deg: null
    small_angle_keep: 1.0
augment:                       # training only; not in the paper
  mirror: 0.0                  # probability that a training sample is served left-right mirrored, angle negated
trim_sigma: 3                  # labels trimmed at mean +- 3 std of the training labels, then mapped onto [-1, 1]
event_percentile: 99.98        # open: per-polarity clip at this percentile of the non-zero training counts
event_scaling: linear          # open: linear = clipped count / clip; log = log(1 + count) / log(1 + clip)
frame_full_scale: 65535        # frames scaled by full scale (uint16 APS)
diff_scaling: linear           # open: linear = 0.5 + 0.5 (I_t - I_t-1) / full scale; log = the released code's
seed: 0                        # validation choice and small-angle subsampling
n_jobs: 1                      # recordings prepared in parallel (-1: all cores)
read_span_s: 5                 # events/frames decoded this many seconds at a time (bounds memory)
chunk_windows: 8               # HDF5 chunk length (windows, or frames) of the cached inputs
compression: blosc_lz4         # blosc_lz4 (hdf5plugin), lzf, gzip or none: blosc_lz4 writes ~4x faster than lzf
compression_level: null        # blosc_lz4: 1-9 (null: 5); gzip: 1-9; lzf: none
cache_dir: ${paths.cache_dir}/samples
