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
