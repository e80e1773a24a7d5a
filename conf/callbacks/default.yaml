defaults:
  - model_checkpoint
  - lr_monitor
  - rich_progress_bar
  - progress_log
  - release_free_memory
  - rollout_pictures
  - _self_
