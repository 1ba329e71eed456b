# A dataset folder in mtlpose.data.format (ours or SPEED+'s synthetic/ with keypoints_path).
_target_: mtlpose.data.datamodule.SpacecraftDataModule
root: ${paths.root}/data/quick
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
