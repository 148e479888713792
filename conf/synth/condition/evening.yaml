# Dusk: ambient light 50x below daylight, headlights and street lamps on. Longer exposures (motion blur) and
# noisier frames; the DVS loses bandwidth in the darker parts and shows more shot noise.
# Parameters as in day.yaml.
defaults:
  - day
  - _self_
light:
  ambient: 0.01
  sky: 0.03 # the sky stays brighter than the ground at dusk
  headlights: 0.002
  lamp_spacing: 35.0
  lamp: 0.003
  lamp_head: 2.0
  windows: 0.02
  visibility: 350.0
dvs:
  threshold_sigma: 0.04
  shot_noise_hz: 0.1
  leak_hz: 0.05
