# n_jobs runs side by side on one machine (joblib/loky processes). The quick grid runs two cells at
# a time on a 2-core CPU, one torch thread each (experiment/quick: torch_threads: 1); with several
# GPUs each worker trains on its own (mtlpose.sweep.gpus).
defaults:
  - joblib
n_jobs: 2
backend: loky
