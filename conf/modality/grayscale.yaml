# The latest APS frame at the end of each window; windows of window_ms set the sample times (as for events).
_target_: evsteer.data.representations.Grayscale
name: grayscale
window_ms: 50
full_scale: ${preparation.frame_full_scale}
