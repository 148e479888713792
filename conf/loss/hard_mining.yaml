# The released code's hard-mining MSE: mean of the k largest squared errors of each batch.
_target_: evsteer.training.module.HardMiningMSELoss
k_max: ${data.batch_size}
k_min: 10
start_epoch: 30
tau: 30
