# One Ray task per cell (needs the 'ray' extra). init.address=auto joins a running cluster.
# Extends the hydra-ray-launcher plugin's `ray` config; this file must not be named ray.yaml, or its
# defaults entry would name the file itself instead of the plugin's config.
defaults:
  - ray
ray:
  init:
    address: null
  remote:
    num_cpus: 1
    num_gpus: 0
