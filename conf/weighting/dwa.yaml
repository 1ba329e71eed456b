# DWA (Liu et al. 2019): weights 1 for epochs 0-1, then T*softmax(ratio of the last two epoch means / T).
_target_: mtlpose.weighting.dwa.DWA
temperature: 2.0
