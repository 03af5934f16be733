# @package _global_
# A few epochs of a few batches each, validation included: the whole loop in seconds; no loggers, in
# <paths.output_dir>/debug/.
output_dir: ${paths.output_dir}/debug
logger: null
callbacks:
  lr_monitor: null     # it needs a logger
trainer:
  max_epochs: 3
  limit_train_batches: 3
  limit_val_batches: 2
