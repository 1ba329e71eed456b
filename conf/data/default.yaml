# A dataset folder in mtlpose.data.format: ours (mtlpose-render). SPEED+: data=speedplus.
_target_: mtlpose.data.datamodule.SpacecraftDataModule
root: ${paths.root}/data/quick
# Splits: files relative to root without .json (<folder>/<name>: images in <folder>/images/).
train: train
validation: validation    # null: hold out a seeded `holdout` share of train instead
test: test                # one split (test/<code>/...) or {domain: split} (test/<domain>/<code>/...)
holdout: 0.2
split_seed: 0
image_size: ${image_size}
batch_size: 16
num_workers: 2
pin_memory: false
cache_images: false       # keep decoded, resized images in memory (small datasets)
keypoints_path: null      # SPEED+ ships no keypoints.json
limit: null               # e.g. {train: 64, validation: 16, test: 16}
augment:                  # photometric only (geometry would change the pose label)
  p: 0.5
  brightness: 0.2
  contrast: 0.2
  blur_sigma: [0.5, 1.5]
  noise_std: [0.01, 0.05]
