# GradNorm (Chen et al. 2018) on the last shared layer; weights T*softmax(s), positive, sum T.
_target_: mtlpose.weighting.gradnorm.GradNorm
alpha: 1.5                 # the paper's value for NYUv2
lr: 0.025                  # internal Adam on the logits (the method-parameter lr of nash-mtl)
initial_loss: epoch_mean   # L(0): epoch_mean (LibMTL; epoch 0 unweighted) | first_step (the paper's first batch;
                           # an untrained head's first loss is far above its scale: see the class docstring)
update_every: 1            # the paper: every step; N > 1 divides the norms' extra cost by N
