# CI preset: one short recording per lighting subset; the whole dataset takes seconds to generate.
name: smoke
seed: 0                   # dataset seed; recording i gets seed = seed * 1000 + i
seconds: 6.0              # length of each recording
recordings_per_subset: 1
conditions: [day, day_sun, evening, night]  # subsets, one condition config (conf/synth/condition) each
