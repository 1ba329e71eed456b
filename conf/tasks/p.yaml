# @package _global_
# Task configuration P: the heads this run builds and trains.
defaults:
  - /task@tasks.pose: pose
