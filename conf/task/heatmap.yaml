# H: keypoint heatmaps at stride 4, pose by EPnP + RANSAC + LM on the confident peaks.
_target_: mtlpose.tasks.heatmap.HeatmapTask
stride: 4
sigma: 2.0
reduction: sum          # pixel sum per map, mean over keypoints and images (SPNv2)
threshold: 0.5          # peak confidence; lowered by threshold_step until min_keypoints pass
threshold_step: 0.1
min_threshold: 0.1
min_keypoints: 6
ransac_px: 4.0          # one heatmap cell
max_depth_m: 50.0       # farther solutions are failures (SPNv2)
