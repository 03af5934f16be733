# Stop when the validation metric has not improved for `patience` validations. Off by default:
# callbacks=[default,early_stopping].
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: null          # null: the model's validation metric
  mode: min
  patience: 20
  min_delta: 0.0
