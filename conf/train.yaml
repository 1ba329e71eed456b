# mtlpose-train: one cell of the grid (a task configuration x a weighting strategy).
#   mtlpose-train tasks=ph weighting=dwa experiment=quick data.root=PATH
# Groups: tasks/ (the paper's 11 configurations + h), weighting/, experiment/ (quick|paper|learn),
# data/, model/, trainer/, tracking/, sweep/ (named grids, see sweeps/), hydra/launcher/.
defaults:
  - _self_               # first, so experiment profiles and sweeps override the values below
  - data: default
  - model: default
  - tasks: ph
  - weighting: ew
  - trainer: default
  - tracking: default
  - experiment: quick
  - sweep: null
  - optional local: default

seed: 0
profile: ${hydra:runtime.choices.experiment}   # tag of the run (quick | paper | learn)
torch_threads: null      # CPU threads of torch (null: all cores); 1 when jobs share the CPU
profile_note: null       # what the profile cannot show (the report's header), set by the profiles
eval_untrained: false    # also test the untrained network first (untrained/...); the label prior is always scored
# Universal settings every group may read.
image_size: ???          # network input (square), set by the experiment profile
paths:
  root: ${oc.env:MTLPOSE_ROOT}      # the repository; set by the entry point when unset
  output_root: ${paths.root}/outputs
  output_dir: ${hydra:runtime.output_dir}

hydra:
  job:
    chdir: false
  run:
    dir: ${paths.output_root}/runs/${hydra:runtime.choices.tasks}-${hydra:runtime.choices.weighting}/${now:%Y%m%d-%H%M%S}
  sweep:
    dir: ${paths.output_root}/sweeps/${tracking.experiment_name}/${now:%Y%m%d-%H%M%S}
    subdir: ${hydra.job.num}-${hydra:runtime.choices.tasks}-${hydra:runtime.choices.weighting}
