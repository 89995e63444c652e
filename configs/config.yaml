# Main job: `python train.py` trains a lane-following policy on the embedded synthetic data.
defaults:
  - _self_
  - data: synthetic
  - preprocess: binarize
  - structure: convspn
  - weights: d
  - model: spn
  - augment: default
  - device: pi3         # the target device whose latency the closed-loop score uses (configs/device/)
  - experiment: null
  - override hydra/launcher: one_machine   # joblib, 2 jobs; slurm / submitit_local / ray: docs/cluster.md

seed: 0
progress: true          # progress bars in the terminal
tensorboard: true       # write TensorBoard logs into the run folder
latency_repeats: 200    # single-frame calls timed for ms_per_frame (one thread)
threads: 1              # torch threads for training (0 = torch's default); on the shared 2-core
                        # machine one thread trained the convspn 2-5x faster than two
fail_fast: null         # null: raise in single runs, record and continue in sweeps
ood_quantile: 0.01      # share of the calibration frames (held-out worlds; else validation, else training) below the OOD threshold

# Closed-loop score in metrics.json (docs/simulator.md, "Closed-loop score"): the exported
# policy drives these tracks at the device's latency through the robot's decision rule.
closed_loop:
  enabled: true
  tracks: [square, figure_eight, mountain]   # the paper's three (names or track files)
  heldout_kinds: [blocks, polygon]           # held-out procedural tracks KIND:SEED (sharp corners)
  heldout_seeds: [0]                         # evaluation seeds < 1000; tune on seeds >= 1000
  seeds: [0]                                 # simulation seeds per track
  distance_m: 0.8                            # metres per run (null: `laps` whole laps): through the corner
                                             # and out of it (docs/simulator.md); whole laps in the benchmark
  laps: 1
  start: sharpest                            # where runs on `tracks` start: zero (the track's start) or
  heldout_start: sharpest                    # sharpest (lead_m before its sharpest turn); held-out runs
  lead_m: 0.3
  start_offset_frac: 0.35                    # sharpest starts: lateral offset (fraction of the half lane)
                                             # towards the inside of the turn (0: centred)
  appearance: default                        # default | sample
  timeout_s: 120                             # wall-clock limit of the whole evaluation
  decision: {confidence_floor: 0.0, slow_factor: 0.5, ood_action: ignore, ood_patience: 1}

# DAgger (docs/simulator.md, "DAgger in the main job"): after training, drive the policy on the
# training tracks at the device's latency, label the visited states with the expert, add them
# and retrain, `iterations` times; each iteration's closed-loop score goes to metrics.json.
dagger:
  iterations: 0                 # 0 = off
  tracks: train                 # train: the run's own training tracks (data=synthetic); or a list of track specs
  max_tracks: 4                 # training tracks driven per iteration
  seeds: [0]                    # simulation seeds per track
  distance_m: 8.0               # metres driven per track per iteration (null: one lap)
  frames_per_iteration: 500     # visited states added per iteration (random subset; null: all)
  keep_data: true               # keep the aggregated data sets dagger/dataK/ (false: delete after training)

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
