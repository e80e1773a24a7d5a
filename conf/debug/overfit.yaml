# @package _global_
# Fit the same batch again and again: the loss must fall to near zero.
defaults:
  - default

trainer:
  max_epochs: 100
  overfit_batches: 1
  check_val_every_n_epoch: 1000
model:
  scheduler: null
