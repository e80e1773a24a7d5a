# Weights & Biases, offline by default (no network needed); `wandb sync <dir>` uploads later.
# Opt in to live logging with logger.wandb.offline=false.
wandb:
  _target_: lightning.pytorch.loggers.wandb.WandbLogger
  save_dir: ${paths.output_dir}
  offline: true
  project: drope-traj
  name: ${task_name}-${hydra:runtime.choices.model}-${hydra:job.num}   # one run per (multirun) job
  group: ${task_name}
  tags: ${tags}
  log_model: false
  prefix: ""
