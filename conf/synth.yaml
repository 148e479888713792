# evsteer-synth: generate a synthetic DDD17-layout dataset (raw rec*.hdf5 + manifest.csv).
# Physics lives in conf/synth/condition/*.yaml, dataset sizes in conf/synth/preset/*.yaml; the dataset's folder
# comes from conf/dataset/synthetic.yaml, the same place training and preparation look.
#   evsteer-synth                                   # default preset into data/synthetic/default
#   evsteer-synth dataset.preset=smoke dataset.n_jobs=2 preview=true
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
