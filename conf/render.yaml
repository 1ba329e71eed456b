# mtlpose-render: the Mitsuba dataset generator. Without a preset: the paper setup (preset=paper),
# 40,000 random poses rendered at 1024 px and written at 512 px (area filter), 70/20/10 splits, the
# realistic look with the Earth in about half of the images.
#   mtlpose-render out_dir=PATH num_images=N seed=S
#   mtlpose-render preset=quick          (480 images at 256 px into data/quick; preset=learn: 3000)
#   mtlpose-render -m shard=0,1 num_shards=2 hydra/launcher=joblib     (shards side by side)
# Presets live in conf/render/preset/ and override only what differs (~preset: these values alone).
defaults:
  - _self_
  - optional preset: paper

repo: ${mtlpose.root:}
name: paper                  # dataset folder name under data/
out_dir: ${repo}/data/${name}
num_images: 40000
seed: 0
mode: random                 # random | trajectory
resolution:
  render: 1024               # rendered (int, or [W, H])
  write: 512                 # written; labels refer to this one
camera:
  fov_deg: 35.0              # horizontal = vertical on a square sensor
  focal_mm: null             # optional lens spec; rejected unless it agrees with fov_deg at the
  pixel_pitch_um: null       # render resolution (the paper's 39.47 mm at 5.86 um does not: 8.7 deg)
spp: 16
max_depth: 4
variant: auto                # auto (llvm_ad_rgb, else scalar_rgb) | llvm_ad_rgb | cuda_ad_rgb | scalar_rgb
method: auto                 # window (only the target's pixels; black space) | full | auto
look: simple                 # simple: flat-shaded boxes, no camera model (quick and learn; their images
                             # stay byte for byte) | realistic: the `realistic` block below (paper, trajectory)
background:
  earth: false               # the analytic Earth (render/earth.py) at the angular size of altitude_km
  earth_probability: 0.5
  altitude_km: 500
  stars: false
  star_count: 3000
  star_brightness: 1.0        # radiance of the brightest stars
poses:
  range_m: [1.0, 25.0]       # random mode: distance to the target centre, uniform
  center_margin: 0.1         # the target centre projects inside [m, 1 - m] of the frame
  attitude_spread_deg: 180   # random mode: attitudes within this angle of attitude_nominal (180: all)
  attitude_nominal: [1.0, 0.0, 0.0, 0.0]   # (w, x, y, z)
  trajectory:
    sequence_length: 100
    start_range_m: 25.0
    end_range_m: 2.0
    tumble_deg_per_frame: [0.0, 2.0]
    orbit_deg: [0.0, 90.0]
sun:
  max_phase_deg: 110         # sun-target-camera angle, 0 = lit from behind the camera
  irradiance: [5.0, 12.0]
sensor:
  exposure_stops: 0.0        # exposure jitter 2**U(-s, s)
  noise_std: [0.0, 0.0]      # Gaussian read noise std on [0, 1] values, drawn per image
realistic:                   # read by look=realistic only
  detail: true               # Tango detail: wrinkled MLI (seeded normal map, roughness map), cell-grid panel,
                             # round antenna mounts (same dimensions and keypoints)
  texture_seed: 0
  exposure: 0.14             # camera gain on the radiance, times the jitter 2**U(-s, s) of sensor.exposure_stops
  earthshine: true           # the Earth's reflected sunlight as a second light
  earth_albedo: 0.3
  full_well_e: 4000          # shot noise: electrons at full scale (0: off); read noise is sensor.noise_std
  defocus_px: [0.3, 0.7]     # Gaussian blur sigma (written px), drawn per image
  bloom: true                # halo around light above full scale
  bloom_sigma_px: 3.0
  bloom_strength: 0.3
model:
  kind: tango                # tango | cad
  parts: []                  # cad: [{file: PATH.obj|ply, material: gold_mli}, ...], one per material
  keypoints: null            # cad: a keypoints.json-format file
  scale: 1.0                 # file units to metres
splits:
  train: 0.7
  validation: 0.2
  test: 0.1
shard: 0
num_shards: 1
merge: true                  # write the split files once every image exists
merge_only: false
png_compression: 1
contact_sheet: 16            # images on contact_sheet.png
progress: true

hydra:
  searchpath:
    - file://${mtlpose.root:}/conf/render
  job:
    chdir: false
  run:
    dir: ${repo}/outputs/render/${name}/${now:%Y%m%d-%H%M%S}
  sweep:
    dir: ${repo}/outputs/render/${name}/multirun-${now:%Y%m%d-%H%M%S}
    subdir: shard${shard}
