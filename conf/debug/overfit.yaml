# @package _global_
# Train and validate on the same first batch over and over (a model that cannot overfit it has a bug); no loggers,
# in <paths.output_dir>/debug/. The integer 1 is one batch (1.0 would be all of them).
output_dir: ${paths.output_dir}/debug
logger: null
callbacks:
  lr_monitor: null     # it needs a logger
trainer:
  limit_train_batches: 1
  limit_val_batches: 1
  max_epochs: 200
