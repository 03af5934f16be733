# Exponential moving average of the weights (Lightning's EMAWeightAveraging): validation and checkpoints use the
# averaged weights. Off by default: callbacks=[default,ema].
ema:
  _target_: lightning.pytorch.callbacks.EMAWeightAveraging
  decay: 0.999
  update_every_n_steps: 1
  update_starting_at_step: null
