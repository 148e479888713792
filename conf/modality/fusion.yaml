# APS + DVS fusion: an event representation's channels stacked with the latest APS frame of each window (the one
# Grayscale picks), both written into one cache file per recording on one window grid. The event part is a
# modality of its own: `modality@modality.events=NAME` swaps it. Both parts take this node's window_ms.
defaults:
  - /schema/modality/fusion@_here_  # types and ranges: evsteer/schema.py
  - /modality@events: events
  - /modality@frames: grayscale
  - _self_

_target_: evsteer.data.representations.Fusion
name: fusion
window_ms: 50
events:
  window_ms: ${..window_ms}
frames:
  window_ms: ${..window_ms}
