# One Ray task per cell (needs the 'ray' extra). init.address=auto joins a running cluster.
defaults:
  - ray
ray:
  init:
    address: null
  remote:
    num_cpus: 1
    num_gpus: 0
