# discriminative (conditional) hard EM: em_warmup epochs of joint hard EM, then extended
# Baum-Welch updates per mini-batch (docs/weights.md, "Conditional hard EM"; the em method
# with em_objective set)
# (fields default to structure.weights.cem.<field> when the structure recommends one)
method: em
epochs: ${oc.select:structure.weights.cem.epochs,5}
batch_size: ${oc.select:structure.weights.cem.batch_size,50}
smoothing: ${oc.select:structure.weights.cem.smoothing,1.0}
patience: ${oc.select:structure.weights.cem.patience,0}
learn_leaves: ${oc.select:structure.weights.cem.learn_leaves,false}
monitor_rows: ${oc.select:structure.weights.cem.monitor_rows,0}
em_step: ${oc.select:structure.weights.cem.em_step,1.0}   # 1: batch EM (M-step per epoch); < 1: stepwise EM, M-step per mini-batch with this step size (convspn only)
max_seconds: ${oc.select:structure.weights.cem.max_seconds,0.0}   # wall-clock budget of weight learning, s (0: none); keeps the best validation parameters
epoch_rows: ${oc.select:structure.weights.cem.epoch_rows,0}   # training rows per epoch, from a running shuffled order (0: all)
val_rows: ${oc.select:structure.weights.cem.val_rows,0}   # validation rows (fixed random subset) the per-epoch selection uses (0: all)
em_objective: ${oc.select:structure.weights.cem.em_objective,conditional_soft}   # joint: log M(x, y); conditional / conditional_soft: discriminative hard EM (EBW updates per mini-batch; denominator: MPE trees with the label unobserved / every class tree weighted by the max-product posterior)
em_ebw: ${oc.select:structure.weights.cem.em_ebw,2.0}   # EBW constant E of em_objective=conditional (> 0; larger: smaller steps)
em_warmup: ${oc.select:structure.weights.cem.em_warmup,2}   # epochs of joint hard EM before the conditional updates
em_class_scores: ${oc.select:structure.weights.cem.em_class_scores,max}   # sum: classify by log P(x, y); max: by the max-product class scores (as hd)
restarts: 1          # weight-learning runs from init seeds seed + 1000 k on the same frames; the best restart_select score is kept
first_restart: 0     # k of the first restart (with restarts=1: train restart k alone)
restart_select: val_acc   # val_acc (ties: val_cll) | val_cll | sel_acc | sel_cll (on the calibration frames)
