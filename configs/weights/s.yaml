# no weight optimization: LearnSPN's proportional weights, random weights for the clustering architecture
method: s
restarts: 1          # weight-learning runs from init seeds seed + 1000 k on the same frames; the best restart_select score is kept
first_restart: 0     # k of the first restart (with restarts=1: train restart k alone)
restart_select: val_acc   # val_acc (ties: val_cll) | val_cll | sel_acc | sel_cll (on the calibration frames)
