# @package _global_
# The paper's grid at the quick profile (a system demo that fits a laptop CPU):
# the 11 task configurations + the H baseline x EW, RLW, DWA, GradNorm. Single-task cells (p, h) are
# the same under every strategy and train once: 2 + 10 x 4 = 42 runs.
#   mtlpose-train sweep=quick                          (or: make sweep)
#   mtlpose-train sweep=quick tasks=p,ph weighting=ew,dwa   (narrowed; the report still works)
defaults:
  - override /hydra/job_logging: cells     # cells log to their own files; the console gets one line each
  - override /hydra/hydra_logging: quiet
  - override /experiment: quick
  - override /hydra/launcher: local_parallel   # 2 cells side by side, one torch thread each

tracking:
  experiment_name: quick

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      tasks: p,h,phbs,pbs,phs,phb,ph,pb,ps,hb,hs,hsb
      weighting: ew,rlw,dwa,gradnorm
  callbacks:
    sweep:
      _target_: mtlpose.sweep.callbacks.SweepCallback
