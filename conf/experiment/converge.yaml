# @package _global_
# Learning curve of head-by-head DRoPE-Traj at the paper's width 64 on a larger generated set
# (results/learning_curve.md). Sized to finish inside one working session on 2 CPU cores:
#   drope-generate output_dir=data/converge/generated seed=100 splits.train.num_scenes=4096 \
#     splits.val.num_scenes=64 splits.test.num_scenes=64
#   for s in train val test; do drope-preprocess "input=data/converge/generated/$s/*.tfrecord*" \
#     output_dir=data/converge/processed/$s num_workers=2; done
#   drope-train experiment=converge hydra.run.dir=logs/converge/train
#   python -m drope_traj.analysis.learning_curve logs/converge/train --out results/learning_curve
# Training only computes the teacher-forced validation loss; the closed-loop curve points are
# the log-spaced step checkpoints (callbacks.step_checkpoints), scored afterwards on 32
# validation scenes against constant velocity and the logged future.
defaults:
  - override /data: generated
  - override /model: head_by_head
  - override /trainer: cpu
  - override /logger: csv

task_name: converge
tags: [converge, head_by_head]
seed: 0

paths:
  data_dir: ${paths.root_dir}/data/converge

data:
  batch_size: 8
  eval_batch_size: 8
  num_workers: 1
  val_subset: 32           # the scenes of the closed-loop curve points

model:
  net:
    dim: 64                # paper width
    num_layers: 2
  num_eval_rollouts: 8
  val_rollout_batches: 0   # closed loop only at the curve points, after training
  realism:
    _target_: drope_traj.metrics.SimAgentsRealism
    config: "2025"
    num_rollouts: ${model.num_eval_rollouts}

callbacks:
  model_checkpoint:
    monitor: val/loss      # no rollouts during training: the best is the teacher-forced loss
  rollout_pictures: null
  step_checkpoints:
    _target_: drope_traj.model.callbacks.StepCheckpoints
    dirpath: ${paths.output_dir}/checkpoints/curve
    steps: [100, 200, 400, 800, 1200, 1600]

trainer:
  max_epochs: -1
  max_steps: 1600         # 12 800 scenes, ~3 epochs; ~1 h on one CPU thread
  val_check_interval: 200  # teacher-forced loss on 4 val batches (32 scenes)
  check_val_every_n_epoch: null
  limit_val_batches: 4
  log_every_n_steps: 20
  limit_test_batches: 4
