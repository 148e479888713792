# evsteer-train: prepare samples, train and test one steering model, track the run in MLflow. evsteer-probe
# composes the same config to fit the linear probe (the `probe` node) alone.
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
  - hparams_search: null    # hparams_search=optuna: a hyperparameter search of the cell (with -m)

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
  weight_decay: 0.0         # L2 penalty (Adam's); none in the released code
scheduler:
  _target_: torch.optim.lr_scheduler.LambdaLR
  _partial_: true
  lr_lambda:
    _target_: evsteer.training.module.InverseTimeDecay
    decay: 1.0e-4
    warmup_steps: 0         # linear ramp of the lr over the first steps (none in the released code)
scheduler_interval: step

# The linear probe fitted beside every run (and alone by evsteer-probe): ridge regression on the same prepared
# samples, each input channel average-pooled to grid = [rows, columns], its penalty the alpha of least
# validation RMSE (features standardised on the training split).
probe:
  grid: [4, 4]
  alphas: [1.0e-3, 1.0e-2, 1.0e-1, 1.0, 10.0, 100.0, 1.0e3, 1.0e4, 1.0e5, 1.0e6]

hydra:
  searchpath:  # experiments/table/ (shipped as evsteer.experiments) is the `table` group (the paper tables)
    - pkg://evsteer.experiments
  run:  # outputs/train/... for evsteer-train, outputs/probe/... for evsteer-probe (the same config)
    dir: ${paths.root_dir}/outputs/${oc.select:hydra.job.name,train}/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
  sweep:
    dir: ${paths.root_dir}/multirun/${oc.select:hydra.job.name,train}/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  callbacks:
    create_experiment:
      _target_: evsteer.training.tracking.CreateExperiment
    die_with_sweep:  # a launcher's worker process (joblib) dies with the sweep's process
      _target_: evsteer.training.signals.DieWithSweep
