# @package _global_
# The system demo: one run (fit + val + test) in about 20 s on a 2-core CPU with data/quick, so the
# 42-run grid fits in about 20 minutes. Small input, a narrow neck and timm's tiny test backbone;
# parameter counts are logged per run, so they show this configuration, not the paper's.
image_size: 96
torch_threads: 1          # on a shared 2-core CPU two torch threads can run 10x slower (spin-waiting)
trainer:
  max_epochs: 2
  limit_train_batches: 10   # 160 images per epoch (reshuffled each epoch)
  log_every_n_steps: 5
data:
  root: ${paths.root}/data/quick
  batch_size: 16
  num_workers: 0          # two cores: a worker would compete with the training step
  cache_images: true
model:
  backbone:
    name: test_efficientnet
  neck:
    width: 32
  bn_momentum:            # few steps: running statistics must settle fast
    neck: 0.1
    heads: 0.1
