# @package _global_
# The paper's Table 1: 40 epochs, batch 16, LR 5e-4 x0.1 at 75 % and 90 %, 512 x 512 input, on a GPU.
defaults:
  - override /trainer: gpu
experiment_name: paper
image_size: 512
trainer:
  max_epochs: 40
data:
  root: ${paths.root}/data/paper
  batch_size: 16
  num_workers: 8
  pin_memory: true
model:
  backbone:
    name: efficientnet_b0
  optim:
    lr: 5.0e-4
