# The latest APS frame at the end of each window; windows of window_ms set the sample times (as for events).
defaults:
  - /schema/modality/grayscale@_here_  # types and ranges: evsteer/schema.py
  - _self_

_target_: evsteer.data.representations.Grayscale
name: grayscale
window_ms: 50
full_scale: ${preparation.frame_full_scale}
