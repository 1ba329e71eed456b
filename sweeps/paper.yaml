# @package _global_
# The paper's grid at the paper profile (Table 1: 40 epochs, batch 16, lr 5e-4, 512 px): for GPUs
# and clusters. 42 runs + 8 extra cells (a second seed of six configurations, two early-stopped
# check cells; see `extra`): 50. Example on SLURM with a shared tracking server:
#   MLFLOW_TRACKING_URI=http://mlflow.internal:5000 mtlpose-train sweep=paper hydra/launcher=slurm \
#       trainer=gpu data.root=/shared/tango40k
defaults:
  - override /hydra/job_logging: cells     # cells log to their own files; the console gets one line each
  - override /hydra/hydra_logging: quiet
  - override /hydra/sweeper: grid        # the product + the extra cells below
  - override /experiment: paper

tracking:
  experiment_name: paper

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      tasks: p,h,phbs,pbs,phs,phb,ph,pb,ps,hb,hs,hsb
      weighting: ew,rlw,dwa,gradnorm
    # Cells beyond the product (mtlpose.sweep.sweeper): a second seed of six configurations, from
    # which the report takes the seed-to-seed spread its intervals include and runs its A/A check
    # (each pair scored like any comparison, the spread taken from the other pairs), and the check cell
    # cells of its power: PH-EW stopped after a third and after two thirds of the same schedule, a
    # large and a moderate loss known to be real, which show what size of effect the grid detects.
    extra:
      - {match: {tasks: p, weighting: ew}, set: [seed=1]}
      - {match: {tasks: h, weighting: ew}, set: [seed=1]}
      - {match: {tasks: ph, weighting: ew}, set: [seed=1]}
      - {match: {tasks: ph, weighting: gradnorm}, set: [seed=1]}
      - {match: {tasks: phbs, weighting: ew}, set: [seed=1]}
      - {match: {tasks: phbs, weighting: gradnorm}, set: [seed=1]}
      - {match: {tasks: ph, weighting: ew}, set: [stop_after=0.34]}   # named ph-ew-s0-stop34
      - {match: {tasks: ph, weighting: ew}, set: [stop_after=0.67]}   # named ph-ew-s0-stop67
  callbacks:
    sweep:
      _target_: mtlpose.sweep.launch_hooks.SweepCallback
