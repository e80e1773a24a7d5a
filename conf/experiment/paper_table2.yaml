# @package _global_
# Table 2 in the paper's setting: the paper's network (no map or neighbour anchor, no lane error),
# rotary rows attending over every element (no attention radii), RPE over its 50 nearest keys,
# on the converge setting's scenes (4 096 generated training scenes, 64 test scenes x 32
# rollouts); the paper's three rows x 3 seeds. The project's own setting (radii + map anchor) is
# the second table, on the same recipe: experiment=project_table2.
# The same recipe for every row, sized so that an RPE job finishes inside one working session on
# 2 CPU cores (<= 2.5 h wall with its test): without radii every real query fills its 50
# neighbours, and RPE's step is 15.9x head-by-head's at 2 scenes x 256 map tokens (8.2 s on a
# loaded host, results/train_step_dense.md; with the radii 4.2x). Hence 256 map tokens per scene
# (as the paper's ablation scale of results/ablation_400.md), batch 4 and 600 steps (2 400 scenes
# seen), not the converge setting's 1 024 tokens, batch 8 and 1 200 steps. Data (labelled with the
# default heading weight 10):
#   drope-generate output_dir=data/converge/generated seed=100 splits.train.num_scenes=4096 \
#     splits.val.num_scenes=64 splits.test.num_scenes=64
#   for s in train val test; do drope-preprocess "input=data/converge/generated/$s/*.tfrecord*" \
#     output_dir=data/converge_paper/processed/$s num_workers=2 scene.max_map_tokens=256; done
#   drope-train experiment=paper_table2                    # all 9 jobs, one after the other
#   drope-train experiment=paper_table2 hydra.mode=RUN model/net/attention=rpe seed=0 \
#     hydra.run.dir=logs/paper_table2/rpe_s0               # one job
# Each job is scored at the end of its schedule (last.ckpt, step 600), as the project's table is,
# on the 64 test scenes x 32 rollouts, then again in a random frame (the frame test):
#   drope-eval experiment=paper_table2 hydra.mode=RUN model/net/attention=rpe seed=0 \
#     ckpt_path=logs/paper_table2/rpe_s0/checkpoints/last.ckpt split=test \
#     model.num_eval_rollouts=32 trainer.limit_test_batches=8 [model.random_frame_shift=1000]
# and collected into results/table2_paper/runs/<variant>_s<seed>/ for drope-bench table2.
# RPE's evaluation of 8 scenes x 32 rollouts took 3.3 GB of RSS once RPE ran its no-gradient path
# in edge blocks (f8e976a; beyond 17 GB and OOM-killed before); the table's RPE jobs were scored
# one scene per batch (data.eval_batch_size=1 trainer.limit_test_batches=64: the same 64 scenes).
defaults:
  - override /data: generated
  - override /model: head_by_head      # the backbone; the sweep swaps model/net/attention
  - override /trainer: cpu
  - override /logger: csv

task_name: paper_table2
tags: [paper, table2]
test: false                            # every job is scored by drope-eval (below), not in training

paths:
  data_dir: ${paths.root_dir}/data/converge_paper

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      seed: 0,1,2                      # every row gets seed 0 before any gets seed 1
      model/net/attention: rpe,intra_head,head_by_head

data:
  batch_size: 4
  eval_batch_size: 8
  num_workers: 1
  val_subset: 32

model:
  net:
    dim: 64                            # paper width
    num_layers: 2
    a2a_radius: null                   # the paper's attention: every element ...
    a2m_radius: null
    m2m_radius: null                   # ... and RPE's 50 nearest (model/net/attention/rpe.yaml)
    map_anchor: false                  # the paper's network: the map only through attention
    neighbour_anchor: false
    lane_error: false
  num_eval_rollouts: 32                # WOSAC's count
  val_rollout_batches: 0               # teacher-forced validation; closed loop on the test split
  realism:
    _target_: drope_traj.metrics.SimAgentsRealism
    config: "2025"
    num_rollouts: ${model.num_eval_rollouts}

callbacks:
  model_checkpoint:
    monitor: val/loss
  rollout_pictures: null
  # RPE's edge lists change size with every batch and fragment malloc's heap within a step: its
  # job here peaked at 13.9 GB of RSS trimmed every 5 steps and was OOM-killed at step 201 beside
  # a second RPE job (23.5 GiB machine); trimmed every step, 10.3-11.3 GiB at most (results/heap_trim.md).
  # Trimming changes no number, so every row of the table gets it.
  release_free_memory:
    every_n_steps: 1

trainer:
  max_epochs: -1
  max_steps: 600
  val_check_interval: 200
  check_val_every_n_epoch: null
  limit_val_batches: 4
  log_every_n_steps: 20
  limit_test_batches: 8                # 64 test scenes at eval_batch_size 8
