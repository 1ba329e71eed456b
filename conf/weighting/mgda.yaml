# MGDA (Sener & Koltun 2018): the min-norm point of the gradients' convex hull, by Frank-Wolfe (TorchJD).
_target_: mtlpose.weighting.torchjd.TorchJD
method: MGDAWeighting      # torchjd.aggregation
scale: mean                # weights on the simplex: x T, EW's sum scale
epsilon: 0.001             # stop when the Frank-Wolfe step is below it (TorchJD's default)
max_iters: 100             # Frank-Wolfe iterations at most (TorchJD's default)
