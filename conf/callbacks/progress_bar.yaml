# A rich progress bar (TQDM if the rich package is missing); trainer.progress_bar=false turns it off.
progress_bar:
  _target_: lightning.pytorch.callbacks.RichProgressBar
