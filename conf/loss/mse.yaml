# Mean squared error on the normalised labels (the paper).
_target_: evsteer.training.module.MSELoss
