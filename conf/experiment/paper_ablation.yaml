# @package _global_
# Paper Table 2 on the SUMO-generated data: every attention variant x 3 seeds, same backbone,
# data and schedule; one run dir + one CSV / TensorBoard / offline-W&B run per job. The best
# checkpoint (val/minADE) of each job is scored closed loop on the test split (minADE, WOSAC
# realism buckets and meta-metric), and `python -m drope_traj.analysis.sweeps` turns the multirun
# into results/ablation_400.md (the converged Table 2 is results/ablation.md, analysis.table2).
#
# Setting of results/ablation_400.md (there: all 7 rows x 3 seeds, ~3.5 h on two CPU cores with reruns; RPE:
# ~65 CPU-minutes and 5-8 GB per job, a rotary one ~4 minutes and ~1 GB, so on a 24 GB machine
# run at most two RPE jobs side by side):
# the quickstart's generated scenes (data/generated, 512 train / 64 val / 64 test) preprocessed
# with at most 256 map tokens, because RPE (kNN-50) costs ~40x a rotary variant per training
# step on a CPU (13 s vs 0.3 s for a batch of 2 scenes; 33 s vs 1.1 s for 4 scenes at 1024 tokens):
#   for s in train val test; do drope-preprocess "input=data/generated/$s/*.tfrecord*" \
#     output_dir=data/ablation/paper/$s scene.max_map_tokens=256; done
#   drope-train experiment=paper_ablation
# Paper-only rows (a command-line sweep replaces the one below):
#   drope-train experiment=paper_ablation model/net/attention=rpe,intra_head,head_by_head,rope_only,scene_centric
# Reduced setting (results/ablation_reduced.md; 21 jobs, ~25 min on a busy 2-core CPU):
#   see that file for the exact command (smaller width, 1 layer, fewer steps and scenes).
# Real WOMD on a GPU (the paper's setting: batch 64, 32 rollouts):
#   drope-train experiment=paper_ablation data=womd trainer=gpu data.batch_size=64 \
#     model.net.num_layers=6 trainer.max_steps=-1 trainer.max_epochs=32 model.num_eval_rollouts=32 \
#     model.realism.num_rollouts=32
defaults:
  - override /data: generated
  - override /model: head_by_head      # the backbone; the sweep swaps model/net/attention
  - override /trainer: cpu
  - override /logger: many             # csv + tensorboard + wandb (offline) with the same names

task_name: paper_ablation
tags: [paper, ablation]
test: true                             # score the best checkpoint on the test split

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      # seed first: the basic sweeper nests in the order listed here (seen: also when the command
      # line re-sets the values),
      # so every variant gets seed 0 before any gets seed 1 and a cut-short sweep still compares
      seed: 0,1,2
      # paper rows, then the beyond-paper options of the attention family
      model/net/attention: rpe,intra_head,head_by_head,rope_only,scene_centric,drope_harmonics,value_transport

data:
  train_dir: ${paths.data_dir}/ablation/paper/train
  val_dir: ${paths.data_dir}/ablation/paper/val
  test_dir: ${paths.data_dir}/ablation/paper/test
  batch_size: 2
  eval_batch_size: 4
  num_workers: 1
  val_subset: 16                       # closed-loop validation on 16 held-out scenes

model:
  net:
    dim: 64                            # paper width
    num_layers: 2
  optimizer:
    lr: 1.0e-2                         # paper (Adan)
  num_eval_rollouts: 8                 # per scene; WOSAC submissions use 32
  val_rollout_batches: 4
  realism:
    _target_: drope_traj.metrics.SimAgentsRealism
    config: "2025"
    num_rollouts: ${model.num_eval_rollouts}

trainer:
  max_epochs: -1
  max_steps: 200
  val_check_interval: 100              # closed-loop validation at steps 100 and 200 (~35 s each)
  check_val_every_n_epoch: null
  log_every_n_steps: 10
  limit_test_batches: 8                # 32 test scenes at eval_batch_size 4
