# The embedded default: synthetic DAVIS346 recordings in the raw DDD17 layout, generated on first use.
name: synthetic
kind: synthetic
preset: default  # synthetic dataset preset: smoke (CI, seconds) or default (several recordings per subset)
root: ${paths.data_dir}/synthetic/${dataset.preset}
manifest: ${dataset.root}/manifest.csv
n_jobs: 2        # recordings generated in parallel processes when the dataset is missing (-1: all cores)
