# The embedded default: synthetic DAVIS346 recordings in the raw DDD17 layout, generated on first use.
# The physics of each lighting subset is a condition config of conf/synth/condition, composed into `conditions`,
# so any parameter is a key like any other (dataset.conditions.night.light.headlights=0.05) and a whole condition
# can be swapped (synth/condition@dataset.conditions.night=evening). `size` picks one of `sizes`.
defaults:
  - /synth/condition@conditions.day: day
  - /synth/condition@conditions.day_sun: day_sun
  - /synth/condition@conditions.evening: evening
  - /synth/condition@conditions.night: night
  - _self_

_target_: evsteer.data.synthetic.SyntheticDataset
name: synthetic
size: default               # one of sizes: smoke (CI, seconds) or default (14 minutes per subset)
sizes:
  smoke:                    # CI: one short recording per lighting subset; the whole dataset takes seconds to make
    seed: 0                 # dataset seed; recording i of subset j (SUBSETS order) gets seed * 1000 + 100 j + i
    seconds: 6.0            # length of each recording
    recordings_per_subset: 1
    conditions: [day, day_sun, evening, night]  # the subsets made, each under dataset.conditions.<subset>
  default:                  # seven 2-minute recordings per subset (14 minutes): results/learning_curve.md has not
    seed: 0                 # flattened at 16 minutes for frames, and 7 x 4 recordings is what 20 minutes of
    seconds: 120.0          # generation on 2 idle cores make (42.7 s a recording, two at a time); each recording
    recordings_per_subset: 7  # gives the paper's alternating 40 s train / 20 s test blocks twice
    conditions: [day, day_sun, evening, night]
root: ${paths.data_dir}/synthetic/${dataset.size}
manifest: ${dataset.root}/manifest.csv
n_jobs: 2                   # recordings generated in parallel processes when the dataset is missing (-1: all cores)
