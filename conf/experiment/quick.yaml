# @package _global_
# The system demo: one run (fit + val + test) in about 20 s on a 2-core CPU with data/quick.
image_size: 128
trainer:
  max_epochs: 3
data:
  root: ${paths.root}/data/quick
  batch_size: 16
  num_workers: 0
  cache_images: true
model:
  backbone:
    name: test_efficientnet
  bn_momentum:
    neck: 0.1
    heads: 0.1
