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
num_rollouts: 8        # rollouts per scene (WOSAC: 32)
max_batches: null      # null = the whole split
num_pictures: 4        # scenes drawn to <output_dir>/rollouts/*.png (+ one GIF)
gif: true
submission: null       # e.g. {account_name: me@example.com, method_name: drope-traj, ...}
