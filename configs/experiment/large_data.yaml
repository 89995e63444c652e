# @package _global_
# Training on tens of thousands of frames (issue 15; docs/pipeline.md, "Scaling past 500 frames"):
# every frame of an npy folder, no augmentation copies (the data are their own augmentation and
# 5 copies of 56k frames pass 8 GB), and weight learning in bounded time: 10,000-row epochs, each
# selected on a fixed 3,000-frame validation subset, stopped by patience or by a 450 s budget
# (the best validation parameters are kept). Measured on 56,172 frames in docs/benchmarks.md.
# Run: python train.py experiment=large_data data.dir=/path/to/npy_folder
defaults:
  - override /data: npy

data:
  n_train: null
  n_test: null
augment:
  copies: 0
weights:
  max_seconds: 450
  epoch_rows: 10000
  val_rows: 3000
  epochs: 60
  patience: 6
