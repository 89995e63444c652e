# generative soft gradient descent (the paper's "g")
# Each field defaults to the structure's recommendation structure.weights.g.<field> when the
# structure config has one (configs/structure/convspn.yaml), else to the value after the comma.
method: g
optimizer: ${oc.select:structure.weights.g.optimizer,sgd}
lr: ${oc.select:structure.weights.g.lr,0.002}
epochs: ${oc.select:structure.weights.g.epochs,10}
batch_size: ${oc.select:structure.weights.g.batch_size,100}
l2: ${oc.select:structure.weights.g.l2,0.0}
patience: ${oc.select:structure.weights.g.patience,0}
learn_leaves: ${oc.select:structure.weights.g.learn_leaves,false}
renormalize: true
monitor_rows: ${oc.select:structure.weights.g.monitor_rows,0}   # training rows the per-epoch metrics use (0: all)
