# The embedded default: frames rendered by spn_torch.lane.render (no download needed).
# Train and test frames come from disjoint procedural tracks (different seeds).
source: synthetic
n_train: 500
n_test: 500
n_valid: 0          # extra validation frames (0: none; else set validation_fraction: 0)
validation_fraction: 0.2   # stratified share of the training frames held out for validation
tracks: 8           # procedural tracks per split
seed: ${seed}
