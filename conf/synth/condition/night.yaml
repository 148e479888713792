# Night: very dark ambient, the own headlight cone falling as 1/z^2, street lamps and lit windows in towns.
# The APS exposure is capped by the frame period: frames are mostly black and grainy. The DVS has strong shot
# noise and a bandwidth of a few Hz in the dark (v2e's noisy low-light preset plus low irradiance).
# Parameters as in day.yaml.
defaults:
  - day
  - _self_
light:
  ambient: 1.0e-4 # sky glow only: ~1 lux, 4 orders of magnitude below daylight
  sky: 5.0e-5
  headlights: 0.002 # low beam: ~20 lux on the road 10 m ahead
  lamp_spacing: 30.0
  lamp: 0.003 # ~30 lux below a street lamp
  lamp_head: 1.0
  windows: 0.01
  visibility: 250.0
dvs:
  threshold_sigma: 0.05
  refractory_us: 1000.0
  shot_noise_hz: 0.5       # ~45k noise events/s over the mostly dark array: the events of a car standing still
  leak_hz: 0.1
