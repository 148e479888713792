# Two event-count histograms (ON, OFF) per window of window_events polarity events rather than of window_ms: the
# windows last as long as the scene takes to make N events, so the number of samples follows its activity.
defaults:
  - /schema/modality/events@_here_  # types and ranges: evsteer/schema.py
  - _self_

_target_: evsteer.data.representations.EventCounts
name: events_fixed_count
window_events: 23000      # 50 ms windows on average on the default day_sun recordings (0.46 M events/s; README)
window_ms: 50             # not the windows' length: their mean on day_sun, for the window_ms tag (run names say N)
percentile: ${preparation.event_percentile}
scaling: ${preparation.event_scaling}
