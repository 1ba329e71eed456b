# @package _global_
# Approach sequences, 25 m -> 2 m with a tumbling target, frames in time order (40 x 100 frames),
# in the realistic look of the paper preset.
name: trajectory
mode: trajectory
num_images: 4000
look: realistic
spp: 8                       # 32 samples per written pixel after the 2 x 2 area filter; the detailed
                             # materials cost more than the simple look's at equal spp
background:
  earth: true
  earth_probability: 0.5
sun:
  irradiance: [7.5, 8.5]
sensor:
  exposure_stops: 0.5
  noise_std: [0.0005, 0.002]
