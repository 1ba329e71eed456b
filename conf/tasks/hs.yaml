# @package _global_
# Task configuration HS: the heads this run builds and trains.
defaults:
  - /task@tasks.heatmap: heatmap
  - /task@tasks.segmentation: segmentation
