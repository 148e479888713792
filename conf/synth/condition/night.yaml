# Night: very dark ambient, the own headlight cone falling as 1/z^2, street lamps and lit windows in towns.
# The APS exposure is capped by the frame period: frames are mostly black and grainy. The DVS has strong shot
# noise and a bandwidth of a few Hz in the dark (v2e's noisy low-light preset plus low irradiance).
# Parameters as in day.yaml.
defaults:
  - day
  - _self_
light:
  ambient: 0.0008
  sky: 0.0004
  headlights: 0.025
  lamp_spacing: 30.0
  lamp: 0.03
  lamp_head: 1.0
  windows: 0.03
  visibility: 250.0
dvs:
  threshold_sigma: 0.05
  refractory_us: 1000.0
  shot_noise_hz: 0.5       # ~45k noise events/s over the mostly dark array: the events of a car standing still
  leak_hz: 0.1
