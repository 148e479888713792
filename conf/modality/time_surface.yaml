# A time surface per window end: exp(-(t_end - t_last) / tau) per output cell and polarity (ON, OFF).
defaults:
  - /schema/modality/time_surface@_here_  # types and ranges: evsteer/schema.py
  - _self_

_target_: evsteer.data.representations.TimeSurface
name: time_surface
window_ms: 50
tau_ms: 50          # the decay time tau: a cell reads 1/e when its latest event is tau old
