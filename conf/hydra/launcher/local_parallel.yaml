# k runs side by side on one machine (joblib/loky processes). On a 2-core CPU one run already
# uses both cores, so this pays off on bigger machines or with one GPU per job.
defaults:
  - joblib
n_jobs: 2
backend: loky
