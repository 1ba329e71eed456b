# mtlpose-train: one cell of the grid (a task configuration x a weighting strategy).
#   mtlpose-train tasks=ph weighting=dwa experiment=quick data.root=PATH
# Groups: tasks/ (the paper's 11 configurations + h), weighting/, experiment/ (quick|paper|learn),
# data/, model/, trainer/, tracking/, callbacks/, reuse/, sweep/ (named grids, see sweeps/), hydra/launcher/.
defaults:
  - _self_               # first, so experiment profiles and sweeps override the values below
  - data: default
  - model: default
  - tasks: ph
  - weighting: ew
  - trainer: default
  - tracking: default
  - callbacks: default
  - reuse: same_code    # what a relaunch reuses: same_code | config | never (conf/reuse/)
  - experiment: quick
  - sweep: null
  - optional local: default

seed: 0
# the MLflow run name: ph-ew-s0, ph-ew-s0-stop34 (a check cell), ph-static-s0-H0.25 (a fixed weight)
run_name: ${hydra:runtime.choices.tasks}-${hydra:runtime.choices.weighting}-s${seed}${mtlpose.early:${stop_after}}${mtlpose.fixed:${oc.select:weighting.weights,null},${oc.select:weighting.of,null}}
torch_threads: null      # CPU threads of torch (null: all cores); 1 when jobs share the CPU
profile_note: null       # what the profile cannot show (the report's header), set by the profiles
eval_untrained: false    # also test the untrained network first (untrained/...); the label prior is always scored
stop_after: null         # a share of trainer.max_epochs: train only that much of the same LR schedule (the
                         # grids' early-stopped check cell, whose known loss the report must detect)
# Universal settings every group may read.
image_size: ???          # network input (square), set by the experiment profile
paths:
  root: ${mtlpose.root:}           # the repository (mtlpose.paths)
  output_root: ${paths.root}/outputs
  output_dir: ${hydra:runtime.output_dir}

hydra:
  job:
    name: train          # the job's log file, train.log (Hydra would name it after the app's module)
    chdir: false
  run:
    dir: ${paths.output_root}/runs/${run_name}/${now:%Y%m%d-%H%M%S}
  sweep:
    dir: ${paths.output_root}/sweeps/${tracking.experiment_name}/${now:%Y%m%d-%H%M%S}
    subdir: ${hydra.job.num}-${run_name}
