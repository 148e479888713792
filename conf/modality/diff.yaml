# Difference of the two latest distinct APS frames at the end of each window (scaling: preparation.diff_scaling).
name: diff
channels: 1
window_ms: 50
