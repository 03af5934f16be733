# Weights & Biases (pip install -e ".[wandb]"); offline=true writes <run folder>/wandb/ for a later `wandb sync`.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  project: fourd
  name: ${run_name}
  offline: false
  log_model: false
