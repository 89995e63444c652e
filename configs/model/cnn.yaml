# Moraes & Salvatore's CNN baseline (conv 32 5x5 + pool, conv 64 5x5 + pool, dense 722, dense 3).
name: cnn
epochs: 30
batch_size: 50
lr: 0.001
weight_decay: 0.0
patience: 5          # early stopping on the validation loss (0: train every epoch)
