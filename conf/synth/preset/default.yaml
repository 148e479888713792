# The embedded default dataset: two 2-minute recordings per lighting subset, so the paper's alternating
# 40 s train / 20 s test blocks give two of each per recording.
name: default
seed: 0                   # dataset seed; recording i gets seed = seed * 1000 + i
seconds: 120.0            # length of each recording
recordings_per_subset: 2
conditions: [day, day_sun, evening, night]  # subsets, one condition config (conf/synth/condition) each
