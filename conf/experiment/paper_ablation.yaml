# @package _global_
# Paper Table 2 ablation: RPE vs intra-head vs head-by-head on real WOMD, same backbone and
# schedule, one run per variant (one run dir and one W&B run per job):
#   drope-train experiment=paper_ablation paths.data_dir=/datasets          # all three, in turn
#   drope-train experiment=paper_ablation hydra/launcher=slurm               # in parallel on SLURM
# Realism metrics on the validation subset need 32 rollouts (WOSAC rules).
defaults:
  - override /data: womd
  - override /trainer: gpu
  - override /logger: wandb

task_name: paper_ablation
tags: [paper, ablation]

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model: rpe,intra_head,head_by_head

data:
  batch_size: 64           # paper

model:
  net:
    dim: 64                # paper
    num_layers: 6
  optimizer:
    lr: 1.0e-2             # paper (Adan)
  num_eval_rollouts: 32
  val_rollout_batches: 8
  realism:
    _target_: drope_traj.metrics.SimAgentsRealism
    config: "2025"
    num_rollouts: 32

trainer:
  max_epochs: 32
