# @package _global_
# Task configuration HB: the heads this run builds and trains.
defaults:
  - /task@tasks.heatmap: heatmap
  - /task@tasks.bbox: bbox
