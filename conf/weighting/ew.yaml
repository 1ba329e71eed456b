# Equal weighting (the paper's default): loss = sum of the task losses.
_target_: mtlpose.weighting.ew.EW
