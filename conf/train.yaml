# drope-train: fit DRoPE-Traj. Compose order: schema, this file, then the groups below.
# Examples:
#   drope-train experiment=quickstart
#   drope-train -m model=rpe,intra_head,head_by_head          # one run dir + dashboard run per job
#   drope-train ckpt_path=logs/train/runs/<run>/checkpoints/last.ckpt   # resume mid-epoch
defaults:
  - train_schema           # structured schema (drope_traj.apps.config): typos and wrong types fail early
  - _self_
  - data: generated
  - model: head_by_head
  - callbacks: default
  - logger: wandb          # offline unless logger.wandb.offline=false
  - trainer: cpu
  - paths: default
  - extras: default
  - hydra: default
  - experiment: null
  - hparams_search: null
  - optional local: default   # git-ignored per-machine settings (conf/local/default.yaml)
  - debug: null

task_name: train
tags: [dev]
train: true
test: false            # also score the best checkpoint on the test split after fitting
ckpt_path: null        # resume from this checkpoint (model, optimizer, loops, data order)
init_from: null        # start a new run from this checkpoint's weights only (fine-tuning)
seed: 42
optimized_metric: val/agent_minADE   # what hparams_search minimises
