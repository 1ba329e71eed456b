# @package _global_
# The quick grid (`make sweep`): every cell learns on a 2-core CPU; 50 cells (sweeps/quick.yaml), its
# times in docs/measurements.md.
# Data: data/quick (conf/render/preset/quick.yaml: the realistic look, 3-6 m, attitudes within 60 deg, 128 px).
# What buys the learning in 180 steps (docs/quick_profile.md): ImageNet weights
# (EfficientNet-Lite0 from an offline package, mtlpose.model.weights), batch 8 at lr 3e-3, frozen
# early stages and NHWC convolutions (cheaper steps), a narrow neck, 96 px input, no augmentation.
# Parameter counts are logged per run: they show this configuration, not the paper's.
image_size: 96
profile_note: >-
  a CPU demo on a narrowed problem (3-6 m, attitudes within 60 deg, 96 px, 180 steps from ImageNet
  weights): it shows that every cell learns and how the strategies compare after short training on
  easy data; the paper's accuracy and its comparisons need the paper profile (40 epochs, 512 px,
  all attitudes, 1-25 m) on a GPU
torch_threads: 1          # two cells side by side (sweeps/quick.yaml), one thread each
trainer:
  max_epochs: 9             # DWA's weights leave 1 from the third epoch (they use two epochs' means):
  limit_train_batches: 20   # 9 short epochs of 160 images make them act on 7/9 of the 180 steps
  check_val_every_n_epoch: 3  # the epoch curve at epochs 2, 5, 8 (DWA reads training losses, not these)
  log_every_n_steps: 1      # every step's losses and weights: what each strategy did
data:
  root: ${paths.root}/data/quick
  batch_size: 8
  num_workers: 0          # two cores: a worker would compete with the training step
  cache_images: true
  augment:
    p: 0                  # 180 x 8 = 1,440 samples of 1,680 images: no image is seen twice, and the
                          # realistic look brings its own noise, defocus and exposure jitter
  limit:
    validation: 48          # the per-epoch curve on a fixed subset; the test set (240) is complete
model:
  backbone:
    name: tf_efficientnet_lite0
    pretrained: lite0
    freeze: 4               # stem + the stride-2/4/8 stages fixed: a cheaper step
  neck:
    width: 32
  bn_momentum:            # few steps: running statistics must settle fast
    neck: 0.1
    heads: 0.1
  optim:
    lr: 3.0e-3
