# evsteer-train: prepare samples, train and test one steering model, track the run in MLflow.
# Every group is swappable on the command line, e.g. `evsteer-train model=resnet18 modality=diff subset=night`.
defaults:
  - _self_
  - paths: default
  - dataset: synthetic
  - subset: day_sun
  - modality: events        # modality.window_ms sets the integration time T
  - preparation: cpu         # paper (the paper's protocol), released (the authors' code), cpu (ours)
  - model: resnet50
  - init: random            # init=imagenet for the paper's pretrained ResNets (needs the weights, see README)
  - loss: mse
  - trainer: default
  - callbacks: default
  - logger: mlflow
  - preset: cpu             # the budget: smoke (CI, ~1 min), cpu (the 2-core machine), paper (a GPU)
  - table: null             # set by the paper-table sweeps (evsteer-reproduce)

seed: 0
ckpt_path: null             # resume from this checkpoint (<run dir>/checkpoints/last.ckpt); new ones go beside it
preset: ${hydra:runtime.choices.preset}  # the budget's name, for run names and tags

data:
  batch_size: 32
  eval_batch_size: 64
  num_workers: 0

# The released code: Adam, lr 1e-4, inverse-time decay of 1e-4 per step.
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-4
scheduler:
  _target_: torch.optim.lr_scheduler.LambdaLR
  _partial_: true
  lr_lambda:
    _target_: evsteer.training.module.InverseTimeDecay
    decay: 1.0e-4
scheduler_interval: step

hydra:
  searchpath:  # experiments/table/ is the `table` group (the paper tables)
    - file://${project_root:}/experiments
  run:
    dir: ${paths.root_dir}/outputs/train/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
  sweep:
    dir: ${paths.root_dir}/multirun/train/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  callbacks:
    create_experiment:
      _target_: evsteer.training.tracking.CreateExperiment
