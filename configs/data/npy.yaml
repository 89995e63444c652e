# Moraes-Salvatore data set folder: train_data.npy, train_labels.npy, test_*.npy, valid_*.npy
# (uint8 (n, 10800) rows of 45x80x3 BGR frames; labels 0=UP 1=LEFT 2=RIGHT).
source: npy
dir: ???            # e.g. data.dir=/data/self_driving_data
n_train: 500        # balanced draw from train (null: all)
n_test: 500         # balanced draw from test (null: all)
n_valid: 0          # balanced draw from valid (0: none; else set validation_fraction: 0)
validation_fraction: 0.2   # stratified share of the training frames held out for validation
validation_split: frames   # frames: stratified frames (this source has no track ids; docs/pipeline.md)
seed: ${seed}
