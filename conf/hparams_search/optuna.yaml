# @package _global_
# Optuna (TPE) search minimising the validation minADE:
#   drope-train -m hparams_search=optuna experiment=quickstart
defaults:
  - override /hydra/sweeper: optuna

optimized_metric: val/agent_minADE

hydra:
  mode: MULTIRUN
  sweeper:
    _target_: hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper
    storage: null          # e.g. sqlite:///optuna.db (in conf/local) to share a study
    study_name: drope_traj
    n_jobs: 1
    direction: minimize
    n_trials: 20
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 1234
      n_startup_trials: 5
    params:
      model.optimizer.lr: interval(0.001, 0.02)
      model.optimizer.weight_decay: interval(0.0, 0.05)
      model.net.num_layers: choice(2, 4, 6)
      model.net.dropout: choice(0.0, 0.1)
