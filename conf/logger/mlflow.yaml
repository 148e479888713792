# MLflow tracking; browse with: mlflow ui --backend-store-uri sqlite:///<project root>/mlflow.db
# A shared server instead: logger.tracking_uri=http://host:5000 (its experiments keep their artifacts in the
# server's artifact root: artifact_location resolves to null for an http(s) URI)
_target_: pytorch_lightning.loggers.MLFlowLogger
tracking_uri: sqlite:///${paths.root_dir}/mlflow.db
experiment_name: ${dataset.name}           # one experiment per dataset
artifact_location: ${unless_server:${logger.tracking_uri},${paths.root_dir}/mlartifacts/${logger.experiment_name}}
log_model: false                           # true: log the best checkpoint as an artifact
