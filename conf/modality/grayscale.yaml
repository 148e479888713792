# The latest APS frame at the end of each window; windows of window_ms set the sample times (as for events).
name: grayscale
channels: 1
window_ms: 50
