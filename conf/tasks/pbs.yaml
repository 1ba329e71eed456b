# @package _global_
# Task configuration PBS: the heads this run builds and trains.
defaults:
  - /task@tasks.pose: pose
  - /task@tasks.bbox: bbox
  - /task@tasks.segmentation: segmentation
