# @package _global_
# The paper setup, and the default without a preset: the realistic look (detailed Tango, analytic
# Earth in about half of the images, the camera model of `realistic` in render.yaml).
name: paper
look: realistic
spp: 8                       # 32 samples per written pixel after the 2 x 2 area filter; the detailed
                             # materials cost more than the simple look's at equal spp
background:
  earth: true
  earth_probability: 0.5
sun:
  irradiance: [7.5, 8.5]     # nearly constant in orbit (+-3.4 % over a year); exposure_stops varies the image
sensor:
  exposure_stops: 0.5
  noise_std: [0.0005, 0.002]
