# SPNv2 at phi = 0: EfficientNet-B0 + BiFPN (P2-P7, width 64, depth 3); optimiser of the paper's Table 1.
_target_: mtlpose.model.network.build_network   # with every key below but optim (the heads come from the tasks)
backbone:
  name: efficientnet_b0      # any timm model with features_only taps at strides 4-32
  pretrained: false          # false | hub (timm's weights, needs the model hub) | lite0 (offline
                             # package, with name=tf_efficientnet_lite0) | a checkpoint path
  freeze: 0                  # leading stages kept fixed (stem = 1); 0 trains everything
neck:
  width: 64
  depth: 3
bn_momentum:                 # null keeps SPNv2's (neck 0.01, heads 0.003); short runs want ~0.1
  neck: null
  heads: null
channels_last: true          # NHWC convolutions: same results, faster on CPU (and with AMP on GPU)
fast_depthwise: true         # CPU: depthwise weight gradients oneDNN is slow at, by a faster route (same values)
optim:                       # MTLModule's optimisation arguments
  optimizer:
    _target_: torch.optim.AdamW
    _partial_: true          # called with the parameter groups and lr
    fused: true              # one kernel for all tensors: a cheaper step (bench/step_levers.py)
  lr: 5.0e-4
  weight_decay: 1.0e-4
  milestones: [0.75, 0.9]    # fractions of the epochs where the LR is multiplied by gamma
  gamma: 0.1
  grad_clip: 1.0
