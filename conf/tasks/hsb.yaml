# @package _global_
# Task configuration HSB: the heads this run builds and trains.
defaults:
  - /task@tasks.heatmap: heatmap
  - /task@tasks.segmentation: segmentation
  - /task@tasks.bbox: bbox
