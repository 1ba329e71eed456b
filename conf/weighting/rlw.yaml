# RLW (Lin et al. 2022): weights softmax(eps), eps ~ N(0, I) drawn every step; weights sum to 1.
_target_: mtlpose.weighting.rlw.RLW
seed: ${seed}          # the run's seed: reproducible draws
