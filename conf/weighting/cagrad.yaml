# CAGrad (Liu et al. 2021): best worst-case update within c*||g0|| of the mean gradient (x T, sum scale).
_target_: mtlpose.weighting.cagrad.CAGrad
c: 0.5                     # LibMTL's calpha default
rescale: 1                 # 0: none, 1: /(1+c^2), 2: /(1+c)
