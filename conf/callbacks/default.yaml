# Best checkpoint on validation (never on test), early stopping, and a last checkpoint to resume from, with the
# optimiser state while the run trains; once it has finished, slim_checkpoints keeps the best one weights-only.
model_checkpoint:
  _target_: pytorch_lightning.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: best-epoch{epoch:03d}
  auto_insert_metric_name: false
  monitor: val/rmse_deg
  mode: min
  save_top_k: 1
  save_last: true
  verbose: true               # one line per epoch: the validation RMSE against the best so far
early_stopping:
  _target_: pytorch_lightning.callbacks.EarlyStopping
  monitor: val/rmse_deg
  mode: min
  patience: 10
channels_last_evaluation:     # validation, test and predict in channels-last memory: 20-40% faster on the CPU
  _target_: evsteer.training.module.ChannelsLastEvaluation
slim_checkpoints:             # when the fit ends: the best checkpoint weights-only, the last one removed
  _target_: evsteer.training.checkpoints.SlimCheckpoints
  keep_last: false            # true: keep last.ckpt (with the optimiser state) to train on later
