# Two event-count histograms (ON, OFF) per window of window_ms (the integration time T).
defaults:
  - /schema/modality/events@_here_  # types and ranges: evsteer/schema.py
  - _self_

_target_: evsteer.data.representations.EventCounts
name: events
window_ms: 50
percentile: ${preparation.event_percentile}
scaling: ${preparation.event_scaling}
