# @package _global_
# The dataset of `make sweep` (the quick grid on a 2-core CPU): 2,400 images rendered at 256 px and
# written at 128 px, with the pose distribution of the learn preset: targets at 3-6 m and attitudes
# within 60 deg of a three-quarter view. Over all of SO(3) and 1-25 m no cell learns in a CPU budget
# of about a minute; this narrows the problem, not the pipeline (the report states the distribution
# and scores the label prior beside every cell). The look is the paper's: the detailed Tango, the
# Earth in about half of the frames, the camera model (noise, defocus, bloom) of render.yaml.
name: quick
num_images: 2400
resolution:
  render: 256
  write: 128
look: realistic
spp: 8                       # as the paper preset: 32 samples per written pixel after the 2 x 2 filter
background:
  earth: true
  earth_probability: 0.5
sun:
  irradiance: [7.5, 8.5]
sensor:
  exposure_stops: 0.5
  noise_std: [0.0005, 0.002]
poses:
  range_m: [3.0, 6.0]
  center_margin: 0.25
  attitude_spread_deg: 60
  attitude_nominal: [0.9063, 0.2988, 0.2988, 0.0]   # 50 deg about (1, 1, 0): bus, panel and antennas in view
