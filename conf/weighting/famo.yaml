# FAMO (Liu et al. 2023): balances log-loss decrease rates; one extra no-grad forward per step.
_target_: mtlpose.weighting.famo.FAMO
lr: 0.025                  # Adam on the logits (paper)
weight_decay: 0.001        # gamma in the NYUv2/QM9/CelebA runs
min_loss: 0.0              # lower bound of every loss
