# @package _global_
# Evidence that the pipeline learns: one PH run on data/learn in <= 15 min on a 2-core CPU, testing
# the untrained network first (untrained/<code>/<metric>) against the same test set.
# The targets are small (median box 30 px at 256 px), so the input stays at the rendered 256 px and
# the budget goes to a small backbone and a narrow neck instead.
defaults:
  - override /tasks: ph
image_size: 256
eval_untrained: true
trainer:
  max_epochs: 4
  log_every_n_steps: 10
data:
  root: ${paths.root}/data/learn
  batch_size: 16
  num_workers: 0
  cache_images: true
  limit:
    validation: 96          # per-epoch validation curve on a fixed subset; the test set is complete
model:
  backbone:
    name: mobilenetv3_small_100   # 0.93 M parameters: capacity for keypoint identities, 1.3 s per step
  neck:
    width: 32
  bn_momentum:
    neck: 0.1
    heads: 0.1
  optim:
    lr: 1.0e-3
