# Two event-count histograms (ON, OFF) per window of window_ms (the integration time T; 50 ms is the paper's best).
name: events
channels: 2
window_ms: 50
