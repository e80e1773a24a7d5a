# DRoPE-Traj: LightningModule + network. The attention variant is the nested group net/attention;
# the variant files next to this one (head_by_head.yaml, rpe.yaml, ...) only switch it.
defaults:
  - net/attention: head_by_head
  - _self_

_target_: drope_traj.model.module.DRoPETrajModule

action_space: ${data.action_space}   # one home: the space the data's action labels were made with

net:
  _target_: drope_traj.nn.network.DRoPETraj
  num_actions: ${drope.num_actions:${model.action_space}}
  dim: 64                  # paper: 64-dim tokens
  num_heads: 4
  num_layers: 4
  ff_mult: 4
  dropout: 0.0
  max_steps: 18            # tokens per agent: steps 0..17 (the last state needs no action)
  temporal_rope_base: 100.0
  num_agent_types: 5
  num_map_kinds: 8
  num_map_subtypes: 16
  num_light_states: 9
  # Attention radius per relation in metres (null: every token, as the paper writes attention).
  # A distance limit keeps every variant's invariances (QCNet / SMART use radius graphs); with it
  # the learning curve closes 0.43-0.46 of the realism gap where dense attention plateaus at
  # 0.34-0.41 (results/learning_curve.md, "Attention radius"). Checkpoints record the radii.
  a2a_radius: 50.0         # agent-agent, per step
  a2m_radius: 30.0         # agent->map
  m2m_radius: 50.0         # map-map
  # Where the nearest lane and road edge lie in each agent's own frame, added to its token at
  # every step (drope_traj.nn.map_anchor); false: the map reaches agents only through attention,
  # as in the paper. Relative poses only, so every variant keeps its invariances. With it the
  # learning curve closes 0.51 of the realism gap at steps 1000-1200 where the radii alone give
  # 0.43-0.45 (results/learning_curve.md, "Map anchor"). Checkpoints record it.
  map_anchor: true
  # In training, the share of agent tokens whose previous action is hidden as "unknown", so that
  # the policy reads its state from pose and motion rather than copying its last action. 0.5
  # closed 0.45 of the gap where 0 closes 0.51, drift unchanged (results/learning_curve.md).
  prev_action_dropout: 0.0
  # Where each agent's leader (the nearest agent ahead in its corridor) and its nearest neighbour
  # lie in its own frame, and their relative velocities, added to its token at every step
  # (drope_traj.nn.neighbour_anchor); false: other agents reach it only through attention, as in
  # the paper. Relative poses only. Checkpoints record it. At the converge setting, two seeds on
  # test: realism +0.006 / +0.019, interactive +0.025 / +0.024, collisions -0.035 / -0.016 (each
  # resolved but seed 0's realism); off while Table 2's rows are trained without it
  # (results/learning_curve.md).
  neighbour_anchor: false
  # With map_anchor: also the agent's lateral offset from its lane and its heading error against
  # it, at lane-keeping scale (tanh of offset / 1 m and of error / 0.1 rad), where the anchor's
  # offsets in units of 10 m move by ~0.03 for a 0.3 m drift (drope_traj.nn.map_anchor).
  # Checkpoints record it. On the quickstart: val gap 0.483 vs 0.485, drift unchanged, since
  # SUMO's lane-centred logs hold both channels at ~0 (results/quickstart_batch.md).
  lane_error: false

optimizer:
  _target_: pytorch_optimizer.Adan
  _partial_: true
  _convert_: all           # plain lists: checkpoints stay loadable with weights_only=True
  lr: 1.0e-2               # paper default
  weight_decay: 0.02
  betas: [0.98, 0.92, 0.99]

# called as scheduler(optimizer, total_steps=...): warm-up + cosine. Resuming with a larger
# trainer.max_steps (training a finished run longer) rebuilds it for the new total and continues it
# at the checkpoint's step: the LR jumps to where a run planned that long would be (module docstring).
scheduler:
  _target_: torch.optim.lr_scheduler.OneCycleLR
  _partial_: true
  max_lr: ${model.optimizer.lr}
  pct_start: 0.05
  anneal_strategy: cos
  div_factor: 10.0
  final_div_factor: 100.0

sampler:
  _target_: drope_traj.model.sampling.Sampler
  temperature: 1.0
  top_k: null
  top_p: 0.95

num_eval_rollouts: 8
val_rollout_batches: 2
rollout_seed: 0
# Frame test (drope-eval): roll every scene out turned by a random angle and moved by up to this
# many metres in x and y, then move the rollouts back before scoring (null: the data's frame).
random_frame_shift: null
# Training targets smoothed uniformly over the vocabulary (0 = plain cross-entropy; val/test
# losses stay plain). 0.1 on the quickstart: 30 % of the test gap instead of 47 %, more collisions
# and off-road (results/quickstart_batch.md).
label_smoothing: 0.0
# Training-loss weight of the tokens of agents that never move in their logged window (parked
# cars: ~65 % of labelled tokens on the generated data); 1 = all tokens alike, 0 = dropped.
# val/moving_loss is the teacher-forced loss of moving vehicles alone, whatever this is.
static_weight: 1.0
use_kv_cache: true
on_nonfinite: fail         # a NaN/inf loss or gradient: fail (naming the scenarios) or skip (counted in train/skipped_steps)
realism: null              # e.g. {_target_: drope_traj.metrics.SimAgentsRealism, config: "2025", num_rollouts: 32}
# Per-scenario realism of the two references (constant velocity, the logged future) is
# deterministic: cache it here so that it costs nothing after the first evaluation.
reference_cache: ${paths.data_dir}/cache/realism_reference.json
# Closed-loop (CAT-K) training instead of teacher forcing; usually a fine-tuning stage started with
# init_from=<teacher-forced checkpoint> (conf/experiment/converge_closed_loop.yaml, results/learning_curve.md).
closed_loop: null          # e.g. {_target_: drope_traj.model.closed_loop.ClosedLoopTraining, top_k: 5}
# Shift some moving agents of each teacher-forced training batch sideways and relabel them back
# onto the log, so that training shows recoveries the lane-centred SUMO logs never do
# (drope_traj.model.recovery, results/learning_curve.md "Recovery"): LateralRecovery holds a
# parallel offset, HeadingRecovery drifts into it with a heading error first.
recovery: null             # e.g. {_target_: drope_traj.model.recovery.HeadingRecovery, probability: 0.25}
# Both relabel with the labeller's cost weights: drope-train takes heading_weight / speed_weight
# from the training shards' manifest (scene.* of drope-preprocess) and refuses others.
