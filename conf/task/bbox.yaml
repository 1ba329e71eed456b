# B: bounding box (SPNv2's box net on P3-P7), Complete-IoU loss.
defaults:
  - anchors@_here_: efficientdet
  - _self_
_target_: mtlpose.tasks.bbox.BBoxTask
depth: 3
