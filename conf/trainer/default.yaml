# Lightning Trainer; seeded runs on the CPU are deterministic.
defaults:
  - /schema/trainer@_here_  # types and ranges: evsteer/schema.py
  - _self_

_target_: pytorch_lightning.Trainer
accelerator: cpu
devices: 1                  # per node; with devices > 1 set strategy too (ddp, or ddp_spawn in sweeps)
num_nodes: 1
strategy: auto
sync_batchnorm: false       # true: BatchNorm statistics over all processes' parts of each batch, as on one device
max_epochs: 100
limit_train_batches: 2000   # the released code: epochs of at most 2000 steps
limit_val_batches: 1.0
limit_test_batches: 1.0
limit_predict_batches: 1.0  # the training-split evaluation of the best checkpoint (the cpu preset samples it)
deterministic: true
log_every_n_steps: 50
num_sanity_val_steps: 0
enable_progress_bar: true   # on a terminal; not in a log file (no tty), where ModelCheckpoint logs a line per epoch
enable_model_summary: false
