# lr-<optimizer> curves in the loggers (needs a logger).
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
