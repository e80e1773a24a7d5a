# @package _global_
# The README's first command: head-by-head DRoPE-Traj on the embedded SUMO-generated data, a few
# minutes on a laptop CPU, then closed-loop evaluation against constant velocity:
#   drope-train experiment=quickstart
#   drope-eval experiment=quickstart ckpt_path=<run dir>/checkpoints/last.ckpt
defaults:
  - override /data: generated
  - override /model: head_by_head
  - override /trainer: cpu
  - override /logger: csv

task_name: quickstart
tags: [quickstart, head_by_head]
seed: 0

data:
  batch_size: 2            # short of steps, not data: batch 8 / 4 / 2 closed 33 / 44 / 47 % of the test gap
  eval_batch_size: 8       #   for the same 2 800 scenes seen (results/quickstart_batch.md)
  num_workers: 0           # batch 2 loads little: the same batches in 151 vs 158 s for 400 steps
                           #   without a loader process on 2 cores (results/quickstart_time.md)
  val_subset: 16           # validation on 16 held-out scenes
  size_batches: true       # batches of similar agent counts: 28 % less training time (results/train_step_size_batches.md)

model:
  net:                     # the network of experiment=converge (results/learning_curve.md), 2 blocks
    dim: 64                # paper width
    num_layers: 2
    neighbour_anchor: true # leader and nearest agent in each token: val gap 0.485 vs 0.460, collisions
                           #   on test 26 vs 29 % (within noise; results/quickstart_batch.md)
  num_eval_rollouts: 32    # WOSAC's count (8 closed 47 % of the test gap, 32 scores 51 %;
                           #   results/quickstart_batch.md); 119 s for 32 test scenes
  realism:                 # WOSAC 2025 realism metrics of drope-eval (and of validation rollouts)
    _target_: drope_traj.metrics.SimAgentsRealism
    config: "2025"
    num_rollouts: ${model.num_eval_rollouts}
  val_rollout_batches: 0   # validation is teacher-forced only: drope-eval right after rolls out the
                           #   test scenes; 16 val scenes x 32 rollouts cost ~1 min (results/quickstart_time.md)

callbacks:
  model_checkpoint:
    monitor: val/loss      # val/agent_minADE needs the rollouts left out above

trainer:
  max_epochs: -1
  max_steps: 1400         # 2 800 scenes seen, 8.5-11 min on 2 CPU cores (fresh clones, README)
  val_check_interval: 1400 # validation (loss, accuracy) once, at the end
  check_val_every_n_epoch: null
  log_every_n_steps: 20
  limit_test_batches: 4    # drope-eval scores 4 x 8 = 32 held-out test scenes
