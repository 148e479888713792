# @package _global_
# The budget of a 2-core CPU (run times in results/README.md): the full frame down-sampled to 64 x 86, 6 epochs of
# at most 25 steps (4800 training samples), validation on at most 5 batches, the whole test split, the training-split
# EVA on a sample of 32 evaluation batches (2048 windows), a higher learning rate than the released code's to make
# up for the few steps, ramped up over the first epoch, and no early stop (the best validation checkpoint is tested).
preparation:
  crop: {top: 2, left: 1, height: 256, width: 344}  # so that 64 x 86 is an exact 4 x 4 block sum of the sensor
  output_size: [64, 86]
optimizer:
  lr: 1.0e-3
scheduler:
  lr_lambda:
    warmup_steps: 25  # the first epoch: without it the first Adam steps threw ResNet50's outputs far off (first-epoch
                      # loss 0.6-1.3 against 0.08-0.10), and one seed in two then predicted the mean angle
trainer:
  max_epochs: 6
  limit_train_batches: 25
  limit_val_batches: 5
  limit_predict_batches: 32
  log_every_n_steps: 5
callbacks:
  early_stopping:
    patience: ${trainer.max_epochs}  # never stops inside the budget: the validation RMSE still falls at epoch 6,
                                     # and a stop after three flat epochs kept an untrained epoch-0 checkpoint
