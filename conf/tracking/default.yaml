# MLflow: a local sqlite store by default; MLFLOW_TRACKING_URI (or tracking.uri=...) points at a server.
uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///${paths.output_root}/mlflow.db}
experiment_name: mtlpose
log_checkpoint: true
