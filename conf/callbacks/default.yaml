defaults:
  - model_checkpoint
  - lr_monitor
  - rich_progress_bar
  - progress_log
  - rollout_pictures
  - _self_
