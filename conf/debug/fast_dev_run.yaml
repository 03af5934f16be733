# @package _global_
# One training and one validation batch, no checkpoints written.
trainer:
  fast_dev_run: true
