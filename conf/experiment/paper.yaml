# @package _global_
# The paper's Table 1: 40 epochs, batch 16, LR 5e-4 x0.1 at 75 % and 90 %, 512 x 512 input, on a GPU.
# data.batch_size is the global batch: under DDP each of the N processes loads 16 / N images.
defaults:
  - override /trainer: gpu
profile_note: the paper's Table 1 schedule; one seed per cell unless the grid repeats seeds
image_size: 512
trainer:
  max_epochs: 40
  check_val_every_n_epoch: 1
data:
  root: ${paths.root}/data/paper
  batch_size: 16
  num_workers: 8
  pin_memory: true
  limit:
    validation: 2000        # the epoch curve on a fixed subset (docs/clusters.md: the cost of a cell)
model:
  backbone:
    name: efficientnet_b0
    pretrained: hub          # timm's ImageNet weights (SPNv2 starts from ImageNet): the hub, or a
                             # staged file on shared storage for offline nodes (docs/clusters.md)
  optim:
    lr: 5.0e-4
