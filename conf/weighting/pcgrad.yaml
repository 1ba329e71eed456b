# PCGrad (Yu et al. 2020): project away conflicting components; sum of projected gradients.
_target_: mtlpose.weighting.pcgrad.PCGrad
seed: ${seed}              # projection order, reproducible
