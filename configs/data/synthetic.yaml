# The embedded default: frames rendered by spn_torch.lane.world (no download needed).
# Train, test and validation frames come from disjoint procedural tracks (different seeds).
# `world` is the distribution they are drawn from; every field, its meaning and its allowed
# range: docs/data.md ("World parameters"). [low, high] is drawn uniformly (one number fixes
# it); {name: weight} are relative frequencies (0 drops a choice). A value outside its
# allowed range is an error naming the field. Patterns, shadows, tape, centre lines and wide
# camera changes are off or narrow here: with 500 training frames they made the policy worse
# (docs/benchmarks.md, "Training worlds"); switch them on with data.world.<field>=...
source: synthetic
n_train: 500
n_test: 500
n_valid: 0          # extra validation frames (0: none; else set validation_fraction: 0)
validation_fraction: 0.2   # share of the training frames (frames) or tracks (tracks) held out for validation
validation_split: frames   # frames: stratified frames; tracks: whole training tracks held out (like the test split),
                           # which drove held-out worlds worse over 3 seeds (docs/benchmarks.md, "Validation split and driving")
tracks: 8           # procedural tracks per split
calibration_frames: 640    # frames rendered from held-out worlds (neither train nor test) to fit the temperature on (0: none)
calibration_tracks: 32     # worlds (procedural tracks) they are spread over; both chosen on a tuning set of other worlds
                           # (docs/benchmarks.md "Calibration set size and objective"; tuning ECE 0.044 with 160 of 16, 0.032 with 640 of 32)
calibration_fit: calibration  # the temperature's fit set: calibration | validation | pooled (both); not early stopping
                              # (docs/pipeline.md "Calibration", docs/benchmarks.md "Calibration on held-out worlds")
calibration_map: evidence     # temperature: one T for every frame | evidence: log T = log_t0 + slope * (max_y log S(x, y) - ref), fitted (NLL)
                              # on the same frames (SPN policies; tuning ECE 0.042 -> 0.033 over seeds 0-4, lower on each:
                              # docs/benchmarks.md "Calibration beyond one temperature")
seed: ${seed}
world:
  # tracks (drawn per track)
  track_kinds: {smooth: 1, blocks: 2, polygon: 1, wavy: 1, crossing: 0}   # crossings come from crossing_tracks below (docs/benchmarks.md, Crossings / Default world)
  lane_width_m: [0.25, 0.42]
  band_width_m: [0.08, 0.16]      # log-uniform
  centre_line_prob: 0
  centre_line_m: [0.02, 0.06]
  sharp_corner_prob: 0.5
  corner_radius_m: [0.3, 0.6]
  crossing_angle_deg: [60, 120]   # crossing tracks: angle between the two driving directions
  crossing_tracks: 1              # this many of each split's `tracks` are crossing tracks, the others drawn from track_kinds
                                  # (library default 0; 1 drove tuning crossings and corners better over seeds 0-2: docs/benchmarks.md, 'Default world')
  stratified_kinds: 1              # the other tracks' kinds follow track_kinds' weights within one track (systematic sampling;
                                  # library default 0; 1 drove tuning blocks laps better over seeds 0-2: docs/benchmarks.md, 'Track kinds per split')
  # markings (per frame)
  tape_prob: 0
  paper_value: [170, 250]
  paper_blue: [0.95, 1.3]
  tape_saturation: [0.35, 0.95]
  tape_value: [50, 240]
  # floor
  floor_hue_deg: [25, 58]
  floor_saturation: [0.15, 0.55]
  floor_value: [85, 160]
  other_floor_prob: 0
  floor_patterns: {plain: 1, planks: 0, tiles: 0}
  floor_texture: [0.02, 0.08]
  pattern_contrast: [0.03, 0.15]
  pattern_scale_m: [0.08, 0.5]
  glare_count: [0, 4]
  glare_strength: [20, 100]
  # light
  light: [0.7, 1.25]
  gradient: 0.15
  vignette: [0, 0.3]
  shadow_count: [0, 0]
  shadow_strength: [0.15, 0.5]
  shadow_softness: [0.01, 0.15]
  background_value: [30, 110]
  # camera
  camera_height_m: [0.16, 0.18]
  camera_pitch_deg: [15, 19]
  camera_roll_deg: [-1, 1]
  camera_hfov_deg: [58, 66]
  # sensor
  blur_sigma_px: [0.2, 1.1]
  motion_blur_prob: 0.1
  motion_blur_px: [0.5, 4]
  noise_sigma: [0.5, 6]
  # poses (normal and recovery, labelled by the expert)
  lateral_frac: 0.6
  heading_std_deg: 14.3
  reverse_prob: 0.5
  recovery_prob: 0.2
  recovery_offset_frac: [0.5, 1]
  recovery_heading_deg: 45
  crossing_focus: 0.5       # crossing tracks: share of normal poses near a crossing (library default 0)
  crossing_focus_m: 1.0
  corner_focus: 0           # share of normal poses (and rollout starts) near a sharp turn (library default 0)
  corner_focus_m: 0.5
  # rollout poses: states of perturbed expert rollouts at the decision rate (corners, overshoots)
  rollout_prob: 0.5
  rollout_length_m: 2.0
  rollout_perturb_prob: 0.1
  rollout_perturb_s: [0.2, 1.0]
  # labels
  expert_lookahead_m: 0.35
