# @package _global_
# The paper's Table 2: {LearnSPN, clustering architecture} x {hd, d, s} x 15 preprocessings,
# 500/500 protocol (90 cells). The paper's g/d columns are its gradient-descent variants; here
# hd = discriminative hard GD, d = discriminative soft GD, s = no optimization (docs/pipeline.md).
# Run: python train.py -m experiment=table2
# After the sweep, SweepTablesCallback writes table2.md, table2.csv, table3.md and
# accuracy_vs_latency.png into the sweep folder (and the progress callback cells.md).
defaults:
  - override /model: spn
  # The paper's protocol: 500 training frames as they are, no augmentation (the default's 4 copies
  # would make 2,000 rows and the clustering architecture's `d` cells take >1,100 CPU s each);
  # every cell the same frames, so the comparison stays fair (docs/table2.md).
  - override /augment: none

progress: false
tensorboard: false
latency_repeats: 50
# The table reports test accuracy and ms/frame only: no closed-loop drive (up to
# closed_loop.timeout_s per cell, a 1M-edge clustering-architecture policy drives slowly).
closed_loop:
  enabled: false
# The per-epoch training metrics of the gradient methods on the first 500 training rows, not all
# 2,000 (augmented) rows: on the clustering architecture (1.04M edges) that evaluation took longer
# than the epoch's updates. It changes no weights (weights.tol is 0, selection uses validation).
structure:
  weights:
    hd: {monitor_rows: 500}
    d: {monitor_rows: 500}

hydra:
  sweeper:
    params:
      structure: learnspn,clusterarch
      weights: hd,d,s
      preprocess: none,binarize,q2,q3,q4,q5,q6,q7,eq,q2_eq,q3_eq,q4_eq,q5_eq,q6_eq,q7_eq
  callbacks:
    tables:
      _target_: spn_torch.lane.reports.SweepTablesCallback
