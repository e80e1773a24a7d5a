# @package _global_
# Base of the debug modes: one CPU process, no callbacks, CSV only, verbose logs.
defaults:
  - override /callbacks: none
  - override /logger: csv
  - override /trainer: cpu

task_name: debug
extras:
  ignore_warnings: false
trainer:
  max_epochs: 1
  detect_anomaly: true
hydra:
  job_logging:
    root:
      level: DEBUG
