# One SLURM array task per cell (submitit). For multi-GPU cells set tasks_per_node = gpus_per_node =
# trainer.devices: each task is one rank (Lightning reads SLURM's environment; rank 0 owns the cell's
# run, mtlpose.sweep.ranks) and data.batch_size stays the global batch.
# Timeout and preemption: submitit requeues the job (SIGUSR2 signal_delay_s before the limit, up to
# max_num_timeout times for timeouts; preemptions do not count); the requeued job finds its own claim
# and resumes its cell from the last epoch's checkpoints/last.ckpt. A paper cell (40 epochs) fits
# one 12 h allocation on one recent GPU by the estimate of docs/clusters.md; the requeues cover a
# slower GPU or a busy file system.
defaults:
  - submitit_slurm
# submitit's SLURM launcher, whose launch survives a job that ends without a result (cancelled,
# killed by its node, crashed at import): that job is reported FAILED and the others are collected.
_target_: hydra_plugins.mtlpose_submitit_launcher.slurm_launcher.SlurmLauncher
partition: gpu
gpus_per_node: 1
tasks_per_node: 1
cpus_per_task: 8
mem_gb: 32
nodes: 1
timeout_min: 720
signal_delay_s: 120
max_num_timeout: 4
array_parallelism: 16
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
