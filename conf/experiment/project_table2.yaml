# @package _global_
# Table 2 in the project's setting: the paper_table2 recipe (same scenes, 256 map tokens, batch 4,
# 600 steps, one torch thread, scored at step 600 on the 64 test scenes x 32 rollouts plus the
# frame test) with the project's network defaults instead of the paper's: attention radii
# 50 / 30 / 50 m for every row (RPE: its 50 nearest inside them) and the map anchor on. The two
# tables then differ only in the network setting, and the budget fits an RPE job in one working
# session (the converge setting's 1 024 map tokens, batch 8 and 1 200 steps do not: ~3 h of RPE
# training alone). Every variant of the project, one seed each:
#   drope-train experiment=project_table2                  # all 7 jobs, one after the other
#   drope-train experiment=project_table2 hydra.mode=RUN model/net/attention=rpe seed=0 \
#     hydra.run.dir=logs/project_table2/rpe_s0             # one job
#   drope-eval experiment=project_table2 hydra.mode=RUN model/net/attention=rpe seed=0 \
#     ckpt_path=logs/project_table2/rpe_s0/checkpoints/last.ckpt split=test \
#     model.num_eval_rollouts=32 trainer.limit_test_batches=8 [model.random_frame_shift=1000]
# Data: as experiment=paper_table2 (data/converge_paper, commands in its header).
defaults:
  - paper_table2
  - _self_

task_name: project_table2
tags: [project, table2]

hydra:
  sweeper:
    params:
      seed: 0
      model/net/attention: rpe,intra_head,head_by_head,scene_centric,rope_only,drope_harmonics,value_transport

model:
  net:
    a2a_radius: 50.0                   # the project's defaults (conf/model/default.yaml)
    a2m_radius: 30.0
    m2m_radius: 50.0
    map_anchor: true
