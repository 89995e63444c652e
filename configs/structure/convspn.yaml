# Deep convolutional SPN (spn_torch.tensorized, docs/convspn.md): K categorical leaves per pixel,
# products over patches merged bottom up, sums per region (shared across regions in the lowest
# stages), one class-conditional sub-network per action under a root over the actions.
name: convspn
components: 8              # K leaves per pixel
channels: [8, 8, 8, 16]    # sums per region after each stage but the last (the last: one per class)
patches: [[2, 2], [2, 2], [2, 2], [2, 2], [3, 5]]   # 45x80 -> 23x40 -> 12x20 -> 6x10 -> 3x5 -> 1x1
shared_stages: 2           # the lowest stages share their sum weights across regions
padding: true              # a grid a patch does not tile is padded with log-1 regions
pairing: aligned           # or shuffled: a random channel permutation per patch offset
leaf_init: data            # leaves start at the per-pixel level frequencies (+ noise)
init_noise: 0.5
smoothing: 1.0
# Weight-learning defaults of this structure, per method: the weights group reads each field
# from here (configs/weights/*.yaml, oc.select); a command-line weights.<field>=... still wins.
weights:
  d: {optimizer: adam, lr: 0.03, epochs: 8, batch_size: 50, patience: 3, learn_leaves: true, hybrid: 0.0, monitor_rows: 500}
  g: {optimizer: adam, lr: 0.03, epochs: 8, batch_size: 50, patience: 3, learn_leaves: true, monitor_rows: 500}
  hd: {optimizer: adam, lr: 0.03, epochs: 8, batch_size: 50, patience: 3, learn_leaves: true, monitor_rows: 500}
  hg: {optimizer: adam, lr: 0.03, epochs: 8, batch_size: 50, patience: 3, learn_leaves: true, monitor_rows: 500}
  em: {epochs: 8, batch_size: 500, smoothing: 1.0, patience: 3, learn_leaves: true, monitor_rows: 500}
  cem: {epochs: 8, batch_size: 50, smoothing: 1.0, patience: 3, learn_leaves: true, monitor_rows: 500, em_objective: conditional_soft, em_ebw: 2.0, em_warmup: 2, em_class_scores: max}
