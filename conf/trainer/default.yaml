_target_: lightning.pytorch.trainer.Trainer
default_root_dir: ${paths.output_dir}
max_epochs: 10
max_steps: -1
accelerator: cpu
devices: 1
num_nodes: 1
precision: 32-true
gradient_clip_val: 1.0
gradient_clip_algorithm: norm
accumulate_grad_batches: 1
check_val_every_n_epoch: 1
val_check_interval: 1.0
limit_train_batches: null
limit_val_batches: null
limit_test_batches: null
log_every_n_steps: 10
num_sanity_val_steps: 0
deterministic: false
fast_dev_run: false
# checkpoints appear under their name only complete, also when /tmp is another disk
plugins:
  - _target_: drope_traj.model.checkpoint_io.AtomicCheckpointIO
