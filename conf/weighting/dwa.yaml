# DWA (Liu et al. 2019): weights 1 for epochs 0-1, then K * softmax(r / temperature) over the K tasks,
# r_k = the ratio of task k's last two epoch mean losses.
_target_: mtlpose.weighting.dwa.DWA
temperature: 2.0
