# checkpoints/best-<epoch>.ckpt on the validation metric.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: null          # null: <run folder>/checkpoints
  filename: best-{epoch:04d}
  monitor: null          # null: the model's validation metric (val/sdf_l1, val/correspondence, val/loss)
  mode: min
  save_top_k: 1
  auto_insert_metric_name: false
