# @package _global_
# The dataset of `make learn` (the evidence that the network learns on a 2-core CPU in 15 minutes):
# 6000 images rendered at 256 px and written at 128 px. From-scratch training cannot learn keypoint
# identities over all of SO(3) and 1-25 m in that budget, so this set narrows the problem, not the
# pipeline: targets at 3-6 m (median box ~50 px, ~13 heatmap cells) and attitudes within 60 deg of a
# three-quarter view. The run reports the label prior (mean attitude and translation) beside the
# untrained network, so what the network learnt from the images stays measurable.
name: learn
num_images: 6000
resolution:
  render: 256
  write: 128
spp: 16
poses:
  range_m: [3.0, 6.0]
  center_margin: 0.25
  attitude_spread_deg: 60
  attitude_nominal: [0.9063, 0.2988, 0.2988, 0.0]   # 50 deg about (1, 1, 0): bus, panel and antennas in view
