# @package _global_
# The quick dataset of `make data`: 480 images rendered directly at 256 px, about a minute on 2 cores.
name: quick
num_images: 480
resolution:
  render: 256
  write: 256
spp: 16
