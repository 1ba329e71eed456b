# @package _global_
# A dataset big enough to learn from on a CPU: 3000 images rendered directly at 256 px.
name: learn
num_images: 3000
resolution:
  render: 256
  write: 256
spp: 16
