# B: bounding box (SPNv2's box net on P3-P7), Complete-IoU loss.
_target_: mtlpose.tasks.bbox.BBoxTask
num_anchors: 9
depth: 3
# Anchors: keep equal to task/pose.yaml.
anchor_scale: 4.0
anchor_scales: [1.0, 1.2599210498948732, 1.5874010519681994]
anchor_ratios: [[1.0, 1.0], [1.4, 0.7], [0.7, 1.4]]
pos_iou: 0.5
neg_iou: 0.4
match_best: true
