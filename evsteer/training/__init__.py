"""Training: the LightningModule, the LightningDataModule, MLflow tracking and the ``evsteer-train`` app."""
