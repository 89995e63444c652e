# A recording in the original robot project's layout: <dir>/<session>/<i>.png + <dir>/<session>_pickle
source: pi_car
dir: ???
test_fraction: 0.3  # share of frames (seeded) kept for testing
n_valid: 0
validation_fraction: 0.2   # stratified share of the training frames held out for validation
validation_split: frames   # frames: stratified frames (this source has no track ids; docs/pipeline.md)
on_missing: skip    # skip (report and count) or error: a pickle entry without a readable frame
seed: ${seed}
