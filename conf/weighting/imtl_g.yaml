# IMTL-G (Liu et al. 2021): update with equal projections on all unit task gradients; weights sum to T.
_target_: mtlpose.weighting.imtl_g.IMTLG
