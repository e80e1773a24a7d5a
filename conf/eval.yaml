# drope-eval: score a checkpoint closed loop on a split; writes a metrics table, rollout pictures
# and (optionally) a WOSAC submission.
#   drope-eval experiment=quickstart ckpt_path=logs/train/runs/<run>/checkpoints/last.ckpt
defaults:
  - eval_schema
  - _self_
  - data: generated
  - model: head_by_head
  - logger: csv
  - trainer: cpu
  - paths: default
  - extras: default
  - hydra: default
  - experiment: null
  - optional local: default
  - debug: null

task_name: eval
tags: [dev]
ckpt_path: ???         # the checkpoint to score
split: test            # test | val
seed: 42
num_pictures: 4        # scenes drawn to <output_dir>/rollouts/*.png (+ one GIF)
gif: true
# Plain progress lines (scenes done / total, rate, ETA) when stdout is no terminal; null: none.
progress:
  _target_: drope_traj.model.callbacks.ProgressLog
  every_s: 30
# Rollouts per scene: model.num_eval_rollouts (WOSAC submissions: 32); how many batches:
# trainer.limit_test_batches.
submission: null       # a drope_traj.womd.submission.SubmissionMetadata node to write one, e.g.
#   submission: {_target_: drope_traj.womd.submission.SubmissionMetadata, account_name: me@x.org,
#     unique_method_name: drope-traj, authors: [me], affiliation: lab, uses_lidar_data: false,
#     uses_camera_data: false, uses_public_model_pretraining: false, num_model_parameters: 1M,
#     acknowledge_complies_with_closed_loop_requirement: true}
