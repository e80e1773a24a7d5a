# Every logger at once.
defaults:
  - csv
  - tensorboard
  - wandb
