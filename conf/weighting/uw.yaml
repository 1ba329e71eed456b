# UW (Kendall et al. 2018): loss = sum L/(2 exp(s)) + s/2 with learnable log-variances s.
_target_: mtlpose.weighting.uw.UW
init_log_var: -0.5         # mtan and LibMTL
param_lr: 0.025            # own parameter group, no weight decay (nash-mtl's method-parameter lr)
