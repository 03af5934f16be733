# Best checkpoint, learning-rate monitor, progress bar. Add more with a list: callbacks=[default,ema,early_stopping].
# checkpoints/last.ckpt (the state to resume from) is not a config choice: train() always writes it, every
# trainer.last_every_n_epochs epochs and at the end.
defaults:
  - model_checkpoint
  - lr_monitor
  - progress_bar
