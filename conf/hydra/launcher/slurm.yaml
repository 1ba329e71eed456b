# One SLURM array task per cell (submitit). For multi-GPU runs set tasks_per_node = gpus_per_node =
# trainer.devices: Lightning then uses the SLURM environment and does not re-execute the sweep.
defaults:
  - submitit_slurm
partition: gpu
gpus_per_node: 1
tasks_per_node: 1
cpus_per_task: 8
mem_gb: 32
nodes: 1
timeout_min: 240
array_parallelism: 16
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
