# The anchors of P and B on P3-P7 (EfficientDet's) and their assignment to the ground-truth box:
# the one definition both tasks take through their defaults list (mtlpose.tasks.anchors).
num_anchors: 9
anchor_scale: 4.0
anchor_scales: [1.0, 1.2599210498948732, 1.5874010519681994]   # 2^0, 2^(1/3), 2^(2/3)
anchor_ratios: [[1.0, 1.0], [1.4, 0.7], [0.7, 1.4]]
pos_iou: 0.5
neg_iou: 0.4
match_best: true
