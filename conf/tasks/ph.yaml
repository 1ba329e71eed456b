# @package _global_
# Task configuration PH: the heads this run builds and trains.
defaults:
  - /task@tasks.pose: pose
  - /task@tasks.heatmap: heatmap
