# @package _global_
# Task configuration PHBS: the heads this run builds and trains.
defaults:
  - /task@tasks.pose: pose
  - /task@tasks.heatmap: heatmap
  - /task@tasks.bbox: bbox
  - /task@tasks.segmentation: segmentation
