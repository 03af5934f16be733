# TensorBoard (the default): <run folder>/tensorboard/ (scalars, images, meshes, hparams with hp_metric).
# Every logger's save_dir is the run folder, set by fourd.pipeline.training.build_trainer.
tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  name: tensorboard
  version: ""
  default_hp_metric: false   # fourd logs hp_metric itself: the run's optimized_metric
