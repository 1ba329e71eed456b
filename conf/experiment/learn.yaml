# @package _global_
# Evidence that the pipeline learns (`make learn`): one PH run on data/learn (conf/render/preset/
# learn.yaml: 3-6 m, attitudes within 60 deg of a nominal view, 128 px) in <= 15 min on a 2-core CPU.
# The untrained network and the label prior are scored on the same test set first
# (untrained/<code>/<metric>, prior/<metric>). A small backbone and a narrow neck buy the epochs.
defaults:
  - override /tasks: ph
image_size: 128
eval_untrained: true
profile_note: >-
  one PH network from random initialisation on a narrowed problem (3-6 m, attitudes within 60 deg,
  128 px): evidence that the pipeline learns, not a comparison of methods
trainer:
  max_epochs: 5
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
    name: mobilenetv3_small_100   # 0.93 M parameters; ~0.48 s per step of 16 at 128 px
  neck:
    width: 32
  bn_momentum:
    neck: 0.1
    heads: 0.1
  optim:
    lr: 1.0e-3
