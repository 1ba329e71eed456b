# @package _global_
# Task configuration H: the heads this run builds and trains.
defaults:
  - /task@tasks.heatmap: heatmap
