# @package _global_
# Task configuration PS: the heads this run builds and trains.
defaults:
  - /task@tasks.pose: pose
  - /task@tasks.segmentation: segmentation
