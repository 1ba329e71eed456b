# @package _global_
# Task configuration PHB: the heads this run builds and trains.
defaults:
  - /task@tasks.pose: pose
  - /task@tasks.heatmap: heatmap
  - /task@tasks.bbox: bbox
