# @package _global_
# One training and one validation batch: does the whole pipeline run?
defaults:
  - default

trainer:
  fast_dev_run: true
