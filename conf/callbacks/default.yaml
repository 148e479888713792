# Best checkpoint on validation (never on test), early stopping, and a last checkpoint to resume from.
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
