# @package _global_
# The paper's grid at the quick profile (a system demo that fits a laptop CPU):
# the 11 task configurations + the H baseline x EW, RLW, DWA, GradNorm. Single-task cells (p, h) are
# the same under every strategy and train once: 2 + 10 x 4 = 42 runs, plus 8 extra cells
# (a second seed of six configurations and two early-stopped check cells; see `extra` below): 50.
#   mtlpose-train sweep=quick                          (or: make sweep)
#   mtlpose-train sweep=quick tasks=p,ph weighting=ew,dwa   (narrowed; the report still works)
defaults:
  - override /hydra/job_logging: cells     # cells log to their own files; the console gets one line each
  - override /hydra/hydra_logging: quiet
  - override /hydra/sweeper: grid        # the product + the extra cells below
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
