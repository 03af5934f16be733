# @package _global_
# Optuna (TPE) search over the deformation stage:  python train.py hparams_search=deformation_optuna [hydra.sweeper.n_trials=...]
# Needs the sweep extra (pip install -e ".[sweep]"). Each trial is one run folder under
# outputs/multirun/<run_name>/<time>/<trial>/; train.py returns optimized_metric (its last validation value),
# which the sweeper minimises; optimization_results.yaml in the multirun folder holds the best parameters.
defaults:
  - override /model: deformation
  - override /hydra/sweeper: optuna

optimized_metric: val/correspondence

hydra:
  mode: MULTIRUN
  sweeper:
    _target_: hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper
    storage: null          # e.g. sqlite:///optuna.db to resume or share a study
    study_name: deformation
    n_jobs: 1
    direction: minimize
    n_trials: 20
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 1234
      n_startup_trials: 10
    params:
      model.optimizer.lr: tag(log, interval(1e-5, 1e-3))
      dataset.batch_size: choice(4, 8, 16)
