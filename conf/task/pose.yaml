# P: direct pose (SPNv2's class + rotation + translation subnets on P3-P7).
defaults:
  - anchors@_here_: efficientdet
  - _self_
_target_: mtlpose.tasks.pose.PoseTask
depth: 3
num_iter: 1
focal_alpha: 0.25
focal_gamma: 2.0
# z = depth_offset_m + depth_scale_m * raw. SPNv2 regresses raw metres (0, 1); the offset starts
# predictions in the middle of the rendered range instead of at 0 m.
depth_offset_m: 12.0
depth_scale_m: 1.0
cls_weight: 1.0
pose_weight: 1.0
