# @package _global_
# One epoch of at most 20 batches under Lightning's simple profiler (the time of each hook, printed at the end); no
# loggers, in <paths.output_dir>/debug/.
output_dir: ${paths.output_dir}/debug
logger: null
callbacks:
  lr_monitor: null     # it needs a logger
trainer:
  max_epochs: 1
  limit_train_batches: 20
  limit_val_batches: 2
  profiler: simple
