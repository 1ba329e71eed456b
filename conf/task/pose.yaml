# P: direct pose (SPNv2's class + rotation + translation subnets on P3-P7).
_target_: mtlpose.tasks.pose.PoseTask
num_anchors: 9
depth: 3
num_iter: 1
# Anchors: keep equal to task/bbox.yaml (both tasks use the same anchors).
anchor_scale: 4.0
anchor_scales: [1.0, 1.2599210498948732, 1.5874010519681994]   # 2^0, 2^(1/3), 2^(2/3)
anchor_ratios: [[1.0, 1.0], [1.4, 0.7], [0.7, 1.4]]
pos_iou: 0.5
neg_iou: 0.4
match_best: true
focal_alpha: 0.25
focal_gamma: 2.0
# z = depth_offset_m + depth_scale_m * raw. SPNv2 regresses raw metres (0, 1); the offset starts
# predictions in the middle of the rendered range instead of at 0 m.
depth_offset_m: 12.0
depth_scale_m: 1.0
cls_weight: 1.0
pose_weight: 1.0
