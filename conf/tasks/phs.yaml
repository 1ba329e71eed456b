# @package _global_
# Task configuration PHS: the heads this run builds and trains.
defaults:
  - /task@tasks.pose: pose
  - /task@tasks.heatmap: heatmap
  - /task@tasks.segmentation: segmentation
