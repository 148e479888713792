# @package _global_
# The budget of a 2-core CPU (run times in results/README.md): the full frame down-sampled to 64 x 86, 5 epochs of
# at most 20 steps (3200 training samples), validation on at most 5 batches, the whole test split, and a higher
# learning rate than the released code's to make up for the few steps.
preparation:
  crop: {top: 2, left: 1, height: 256, width: 344}  # so that 64 x 86 is an exact 4 x 4 block sum of the sensor
  output_size: [64, 86]
optimizer:
  lr: 1.0e-3
trainer:
  max_epochs: 5
  limit_train_batches: 20
  limit_val_batches: 5
  log_every_n_steps: 5
callbacks:
  early_stopping:
    patience: 3
