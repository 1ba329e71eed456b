# @package _global_
# Approach sequences, 25 m -> 2 m with a tumbling target, frames in time order (40 x 100 frames).
name: trajectory
mode: trajectory
num_images: 4000
