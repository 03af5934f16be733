# Weights & Biases (pip install -e ".[wandb]"); offline=true writes <run folder>/wandb/ for a later `wandb sync`.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  project: fourd
  name: ${run_name}
  tags: ${tags}            # the run's tags (tags=[baseline,cpu])
  offline: false
  log_model: false
