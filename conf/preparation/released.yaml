# The authors' released code (uzh-rpg/cvpr18_event_steering_angle), where it differs from the paper text.
defaults:
  - paper
  - _self_

name: released
crop: {top: 0, left: 73, height: 200, width: 200}  # top 200 rows x centre 200 columns, no resize
output_size: [200, 200]
label_offset_us: null
label_offset_windows: 6        # 6 bins ahead (0.3 s at 50 ms)
filters:
  train:
    min_speed_kmh: 23
  eval:
    min_speed_kmh: 15
diff_scaling: log              # (log(I_t + 1e-3) - log(I_t-1 + 1e-3)) / (log 255 - log 1e-3), on 8-bit values
