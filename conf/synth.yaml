# evsteer-synth: generate a synthetic DDD17-layout dataset (raw rec*.hdf5 + manifest.csv).
# The dataset node (conf/dataset/synthetic.yaml: sizes, the conditions' physics, the folder) is the one training
# and preparation compose, so this makes exactly the dataset they read.
#   evsteer-synth                                   # the default size into data/synthetic/default
#   evsteer-synth dataset.size=smoke dataset.n_jobs=2 preview=true
#   evsteer-synth dataset.conditions.night.light.headlights=0.05   # a changed parameter: regenerated
defaults:
  - paths: default
  - dataset: synthetic
  - _self_

force: false              # regenerate even if the dataset exists with the same config hash
preview: false            # also write <recording>.png: APS frame | event histogram | steering trace

hydra:
  run:
    dir: ${paths.root_dir}/outputs/synth/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
