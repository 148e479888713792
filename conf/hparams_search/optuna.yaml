# @package _global_
# A hyperparameter search of one cell (the model, modality, subset, preset... the command line sets) with Hydra's
# Optuna sweeper (the `optuna` extra): `evsteer-train -m hparams_search=optuna model=resnet18
# hydra.sweeper.n_trials=20`.
# Each trial fits and validates only, never touching the test split, and returns the best validation value of
# search.objective over its epochs, which the sampler minimises; MLflow holds one parent run per search with every
# trial as its child (evsteer.training.search).
defaults:
  - override /hydra/sweeper: optuna

search:
  name: optuna
  objective: val/rmse_deg   # or val/loss: a validation metric, minimised (the test split is never evaluated)

hydra:
  sweeper:
    direction: minimize
    n_trials: 20
    n_jobs: 1               # trials one after another (the sampler learns from each)
    storage: null           # the study lives in memory; MLflow keeps the trials
    study_name: null
    sampler:
      seed: ${seed}         # the same seed, the same trials
    params:
      optimizer.lr: tag(log, interval(1e-5, 1e-2))
      optimizer.weight_decay: tag(log, interval(1e-6, 1e-2))
      data.batch_size: choice(8, 16, 32, 64)
  callbacks:
    search_parent:          # the parent run: the search space, then the best trial's params and value
      _target_: evsteer.training.search.SearchParentRun
