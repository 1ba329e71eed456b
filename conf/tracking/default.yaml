# MLflow: a local sqlite store by default; MLFLOW_TRACKING_URI (or tracking.uri=...) points at a server.
uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///${paths.output_root}/mlflow.db}
experiment_name: mtlpose
log_model: true             # a finished run's weights (model/weights.pt) as its artifact, else in its folder
logger:                      # Lightning's logger; the run itself is opened by mtlpose.record.store (or a sweep)
  _target_: mtlpose.training.callbacks.RunLogger   # Lightning's MLFlowLogger; a sweep job records how its cell ends
  experiment_name: ${tracking.experiment_name}
  tracking_uri: ${tracking.uri}   # always explicit: Lightning's default is a file store, which MLflow 3 rejects
