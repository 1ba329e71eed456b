# @package _global_
# Task configuration PB: the heads this run builds and trains.
defaults:
  - /task@tasks.pose: pose
  - /task@tasks.bbox: bbox
