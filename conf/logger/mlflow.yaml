# MLflow tracking; browse with: mlflow ui --backend-store-uri sqlite:///<project root>/mlflow.db
# A server instead: logger.tracking_uri=http://host:5000 logger.artifact_location=null
_target_: pytorch_lightning.loggers.MLFlowLogger
tracking_uri: sqlite:///${paths.root_dir}/mlflow.db
experiment_name: ${dataset.name}           # one experiment per dataset
artifact_location: ${paths.root_dir}/mlartifacts/${logger.experiment_name}
log_model: false                           # true: log the best checkpoint as an artifact
