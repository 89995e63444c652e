# discriminative hard gradient descent (MPE counts, label observed minus unobserved)
# Each field defaults to the structure's recommendation structure.weights.hd.<field> when the
# structure config has one (configs/structure/convspn.yaml), else to the value after the comma.
method: hd
optimizer: ${oc.select:structure.weights.hd.optimizer,sgd}
lr: ${oc.select:structure.weights.hd.lr,0.01}
epochs: ${oc.select:structure.weights.hd.epochs,10}
batch_size: ${oc.select:structure.weights.hd.batch_size,100}
l2: ${oc.select:structure.weights.hd.l2,0.0}
patience: ${oc.select:structure.weights.hd.patience,0}
learn_leaves: ${oc.select:structure.weights.hd.learn_leaves,false}
renormalize: true
monitor_rows: ${oc.select:structure.weights.hd.monitor_rows,0}   # training rows the per-epoch metrics use (0: all)
max_seconds: ${oc.select:structure.weights.hd.max_seconds,0.0}   # wall-clock budget of weight learning, s (0: none); keeps the best validation parameters
epoch_rows: ${oc.select:structure.weights.hd.epoch_rows,0}   # training rows per epoch, from a running shuffled order (0: all)
val_rows: ${oc.select:structure.weights.hd.val_rows,0}   # validation rows (fixed random subset) the per-epoch selection uses (0: all)
restarts: 1          # weight-learning runs from init seeds seed + 1000 k on the same frames; the best restart_select score is kept
first_restart: 0     # k of the first restart (with restarts=1: train restart k alone)
restart_select: val_acc   # val_acc (ties: val_cll) | val_cll | sel_acc | sel_cll (on the calibration frames)
