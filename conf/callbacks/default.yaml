defaults:
  - model_checkpoint
  - lr_monitor
  - rich_progress_bar
  - rollout_pictures
  - _self_
