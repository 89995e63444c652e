# The default launcher: Hydra's joblib launcher, two cells at a time on this machine.
# `hydra.launcher.n_jobs=N` changes the number of parallel cells (docs/cluster.md).
defaults:
  - joblib

n_jobs: 2
