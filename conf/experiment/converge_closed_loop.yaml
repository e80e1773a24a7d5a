# @package _global_
# Closed-loop (CAT-K) fine-tuning of the converge run (results/learning_curve.md, "Closed-loop
# fine-tuning"): start from the teacher-forced step-1000 weights (a new run: fresh optimizer and a
# short one-cycle schedule at a tenth of the learning rate), roll the policy out during training
# with each agent executing the nearest-to-log of its top-k actions, and train on the actions that
# lead back to the log from the simulated states (drope_traj.model.closed_loop).
#   drope-train experiment=converge_closed_loop hydra.run.dir=logs/converge/closed_loop
# The teacher-forced control, same start and schedule:
#   drope-train experiment=converge_closed_loop model.closed_loop=null task_name=converge_tf_finetune \
#     hydra.run.dir=logs/converge/tf_finetune
# and the curve points of either: python -m drope_traj.analysis.learning_curve <run dir> --out <prefix>
defaults:
  - converge

task_name: converge_closed_loop
tags: [converge, head_by_head, closed_loop]
init_from: ${paths.root_dir}/logs/converge/train/checkpoints/curve/step_001000.ckpt

model:
  closed_loop:
    _target_: drope_traj.model.closed_loop.ClosedLoopTraining
    top_k: 5
  optimizer:
    lr: 1.0e-3             # a tenth of the teacher-forced run's: fine-tuning, not a restart

callbacks:
  step_checkpoints:
    steps: [100, 200, 300]

trainer:
  max_steps: 300           # 2 400 scenes on top of the 8 000 the start had seen
  val_check_interval: 100
