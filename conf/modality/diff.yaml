# Difference of the two latest distinct APS frames at the end of each window.
defaults:
  - /schema/modality/diff@_here_  # types and ranges: evsteer/schema.py
  - _self_

_target_: evsteer.data.representations.GrayscaleDiff
name: diff
window_ms: 50
full_scale: ${preparation.frame_full_scale}
scaling: ${preparation.diff_scaling}
