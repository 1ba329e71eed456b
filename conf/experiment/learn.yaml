# @package _global_
# Evidence that the pipeline learns: one PH run on data/learn within 15 min on a 2-core CPU.
defaults:
  - override /tasks: ph
image_size: 128
eval_untrained: true
trainer:
  max_epochs: 10
data:
  root: ${paths.root}/data/learn
  batch_size: 16
  num_workers: 1
  cache_images: true
model:
  backbone:
    name: efficientnet_b0
  bn_momentum:
    neck: 0.1
    heads: 0.1
  optim:
    lr: 1.0e-3
