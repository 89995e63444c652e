# hard EM: every distribution proportional to its MPE counts + smoothing, once per epoch
# (fields default to structure.weights.em.<field> when the structure recommends one)
method: em
epochs: ${oc.select:structure.weights.em.epochs,5}
batch_size: ${oc.select:structure.weights.em.batch_size,500}
smoothing: ${oc.select:structure.weights.em.smoothing,1.0}
patience: ${oc.select:structure.weights.em.patience,0}
learn_leaves: ${oc.select:structure.weights.em.learn_leaves,false}
monitor_rows: ${oc.select:structure.weights.em.monitor_rows,0}
em_step: ${oc.select:structure.weights.em.em_step,1.0}   # 1: batch EM (M-step per epoch); < 1: stepwise EM, M-step per mini-batch with this step size (convspn only)
max_seconds: ${oc.select:structure.weights.em.max_seconds,0.0}   # wall-clock budget of weight learning, s (0: none); keeps the best validation parameters
epoch_rows: ${oc.select:structure.weights.em.epoch_rows,0}   # training rows per epoch, from a running shuffled order (0: all)
val_rows: ${oc.select:structure.weights.em.val_rows,0}   # validation rows (fixed random subset) the per-epoch selection uses (0: all)
em_objective: ${oc.select:structure.weights.em.em_objective,joint}   # joint: log M(x, y); conditional / conditional_soft: discriminative hard EM (EBW updates per mini-batch; denominator: MPE trees with the label unobserved / every class tree weighted by the max-product posterior)
em_ebw: ${oc.select:structure.weights.em.em_ebw,2.0}   # EBW constant E of em_objective=conditional (> 0; larger: smaller steps)
em_warmup: ${oc.select:structure.weights.em.em_warmup,0}   # epochs of joint hard EM before the conditional updates
em_class_scores: ${oc.select:structure.weights.em.em_class_scores,sum}   # sum: classify by log P(x, y); max: by the max-product class scores (as hd)
restarts: 1          # weight-learning runs from init seeds seed + 1000 k on the same frames; the best restart_select score is kept
first_restart: 0     # k of the first restart (with restarts=1: train restart k alone)
restart_select: val_acc   # val_acc (ties: val_cll) | val_cll | sel_acc | sel_cll (on the calibration frames)
