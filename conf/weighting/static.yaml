# Fixed weights per task code, used as given (not normalised): loss = sum_k w_k L_k. Every code
# weighs 1 by default, so the defaults train EW's network; a code the cell does not train is ignored.
# The fixed-weight front (sweeps/front.yaml) sets them:  mtlpose-train tasks=ph weighting=static weighting.weights.H=0.25
_target_: mtlpose.weighting.static.Static
weights: {P: 1.0, H: 1.0, B: 1.0, S: 1.0}
of: null        # a held-fixed twin: the strategy whose cell's mean weights the sweep job sets here
source: null    # ... and that cell's run, set with them
