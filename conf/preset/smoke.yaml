# @package _global_
# CI smoke test: the smallest synthetic dataset, a tiny input, one epoch of a few batches (~1 minute end to end).
dataset:
  size: smoke               # the synthetic dataset's smallest size (unused by other datasets)
preparation:
  output_size: [64, 86]     # PilotNet and CNN-LSTM need at least 61 x 61
  split:                    # the smoke recordings last seconds: 2 s train / 1 s test sequences
    train_s: 2
    test_s: 1
data:
  batch_size: 8
  eval_batch_size: 32
trainer:
  max_epochs: 1
  limit_train_batches: 4
  limit_val_batches: 2
  limit_test_batches: 4
  log_every_n_steps: 1
  enable_progress_bar: false
