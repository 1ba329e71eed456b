# Aligned-MTL (Senushkin et al. 2023): align the task gradients' principal components (LibMTL's sum scale).
_target_: mtlpose.weighting.aligned_mtl.AlignedMTL
