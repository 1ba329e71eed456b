# S: binary mask at stride 4.
_target_: mtlpose.tasks.segmentation.SegmentationTask
stride: 4
loss: mse               # the paper; bce is SPNv2's
