# TensorBoard and CSV together (add wandb with logger=[many,wandb]).
defaults:
  - tensorboard
  - csv
