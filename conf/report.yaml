# mtlpose-report: rebuild a sweep's report from MLflow.
#   mtlpose-report tracking.experiment_name=quick              (latest sweep of that grid)
#   mtlpose-report tracking.experiment_name=quick parent_run_id=<id>
defaults:
  - tracking: default
  - _self_

parent_run_id: null       # null: the latest sweep of the experiment
out_dir: null             # null: outputs/reports/<experiment>/<sweep_id>
log_to_parent: true
tracking:
  experiment_name: quick
paths:
  root: ${mtlpose.root:}
  output_root: ${paths.root}/outputs
hydra:
  run:
    dir: ${paths.output_root}/reports/.hydra/${now:%Y%m%d-%H%M%S}
  output_subdir: null
