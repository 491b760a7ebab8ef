# Parallel local jobs (hydra-joblib-launcher): sdqn-train -m hydra/launcher=local_parallel ...
defaults:
  - joblib
n_jobs: 2
