# @package _global_
# One training and one validation batch, no checkpoints written, no loggers, in <paths.output_dir>/debug/
# (Lightning's fast_dev_run; trainer.fast_dev_run=3 runs three of each).
output_dir: ${paths.output_dir}/debug
logger: null
callbacks:
  lr_monitor: null     # it needs a logger
trainer:
  fast_dev_run: true
