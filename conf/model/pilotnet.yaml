# PilotNet (Bojarski et al. 2016), Table 6 baseline on grayscale; needs inputs of at least 61 x 61 pixels.
defaults:
  - /schema/model@_here_  # types and ranges: evsteer/schema.py
  - _self_

name: pilotnet
imagenet: false             # random init only
min_input_px: 61            # its unpadded convolutions need at least 61 x 61 pixels
sequence_length: null
net:
  _target_: evsteer.models.PilotNet
  batch_norm: true          # after each convolution: without it 150 cpu-recipe steps stay near a constant output
