# @package _global_
# The fixed-weight front of the quick grid (make front, after make sweep): does a strategy buy
# anything beyond its weights? In the quick grid's experiment, beside its cells, reported with them
# (the grid's report gains front.csv, fig_front.png and the "fixed weight" claims):
#   * the PH front: w_H / w_P on a log2 grid from 1/16 to 16 (w_P = 1); ratio 1 is EW's network,
#     the grid's PH-EW cell, read from the grid rather than trained again;
#   * the scale of S: PS with w_S / w_P from 1/64 to 1/2 (ratio 1: the grid's PS-EW), beside P alone;
#   * each dynamic strategy's PH and PHBS cell with its own mean weights held fixed (its twin).
#   mtlpose-train -m sweep=front                       (or: make front)
defaults:
  - quick
  - _self_

hydra:
  sweeper:
    params:
      tasks: ph
      weighting: static
      weighting.weights.H: 0.0625,0.125,0.25,0.5,2,4,8,16
    also:
      - {tasks: ps, weighting: static, weighting.weights.S: "0.015625,0.03125,0.0625,0.125,0.25,0.5"}
      - {tasks: "ph,phbs", weighting: static, weighting.of: "rlw,dwa,gradnorm"}
    extra: []
  callbacks:
    sweep:
      front: true
