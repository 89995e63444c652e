# Moraes & Salvatore's DFN baseline (one hidden layer of 722 ReLU units).
name: dfn
epochs: 40
batch_size: 50
lr: 0.001
weight_decay: 0.0
patience: 5          # early stopping on the validation loss (0: train every epoch)
