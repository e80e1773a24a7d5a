# last.ckpt (resume) + the best checkpoint by validation per-agent minADE.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch_{epoch:03d}-step_{step}"
  monitor: val/agent_minADE
  mode: min
  save_last: true
  save_top_k: 1
  auto_insert_metric_name: false
  every_n_train_steps: null
  save_on_train_epoch_end: false
