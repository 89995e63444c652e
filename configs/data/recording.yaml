# A session (or a folder of sessions) written by the robot's recorder, deploy/record.py.
source: recording
dir: ???
test_fraction: 0.3
n_valid: 0
validation_fraction: 0.2   # stratified share of the training frames held out for validation
validation_split: frames   # frames: stratified frames (this source has no track ids; docs/pipeline.md)
on_missing: skip
seed: ${seed}
