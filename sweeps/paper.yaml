# @package _global_
# The paper's grid at the paper profile (Table 1: 40 epochs, batch 16, lr 5e-4, 512 px): for GPUs
# and clusters. 42 runs. Example on SLURM with a shared tracking server:
#   MLFLOW_TRACKING_URI=http://mlflow.internal:5000 mtlpose-train sweep=paper hydra/launcher=slurm \
#       trainer=gpu data.root=/shared/tango40k
defaults:
  - override /hydra/job_logging: cells     # cells log to their own files; the console gets one line each
  - override /hydra/hydra_logging: quiet
  - override /experiment: paper

tracking:
  experiment_name: paper

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      tasks: p,h,phbs,pbs,phs,phb,ph,pb,ps,hb,hs,hsb
      weighting: ew,rlw,dwa,gradnorm
  callbacks:
    sweep:
      _target_: mtlpose.sweep.callbacks.SweepCallback
