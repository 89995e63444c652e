# @package _global_
# The paper's Table 2: {LearnSPN, clustering architecture} x {hd, d, s} x 15 preprocessings,
# 500/500 protocol (90 cells). The paper's g/d columns are its gradient-descent variants; here
# hd = discriminative hard GD, d = discriminative soft GD, s = no optimization (docs/pipeline.md).
# Run: python train.py -m experiment=table2
# After the sweep, SweepTablesCallback writes table2.md, table2.csv, table3.md and
# accuracy_vs_latency.png into the sweep folder (and the progress callback cells.md).
defaults:
  - override /model: spn

progress: false
tensorboard: false
latency_repeats: 50

hydra:
  sweeper:
    params:
      structure: learnspn,clusterarch
      weights: hd,d,s
      preprocess: none,binarize,q2,q3,q4,q5,q6,q7,eq,q2_eq,q3_eq,q4_eq,q5_eq,q6_eq,q7_eq
  callbacks:
    tables:
      _target_: spn_torch.lane.reports.SweepTablesCallback
