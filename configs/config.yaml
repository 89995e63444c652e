# Main job: `python train.py` trains a lane-following policy on the embedded synthetic data.
defaults:
  - _self_
  - data: synthetic
  - preprocess: binarize
  - structure: convspn
  - weights: d
  - model: spn
  - augment: default
  - experiment: null
  - override hydra/launcher: one_machine   # joblib, 2 jobs; slurm / submitit_local / ray: docs/cluster.md

seed: 0
progress: true          # progress bars in the terminal
tensorboard: true       # write TensorBoard logs into the run folder
latency_repeats: 200    # single-frame calls timed for ms_per_frame (one thread)
threads: 1              # torch threads for training (0 = torch's default); on the shared 2-core
                        # machine one thread trained the convspn 2-5x faster than two
fail_fast: null         # null: raise in single runs, record and continue in sweeps
ood_quantile: 0.01      # share of validation frames below the out-of-distribution threshold

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra:job.num}
  job:
    chdir: false
  callbacks:
    sweep_progress:  # -m sweeps: a line per finished cell, then the table of cells (cells.md)
      _target_: spn_torch.lane.sweep_progress.SweepProgressCallback
