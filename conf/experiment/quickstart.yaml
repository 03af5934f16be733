# @package _global_
# CPU-sized stage-1 networks for the quickstart on the embedded synthetic dataset (minutes, not days): the tri-plane
# encoder sizes both stage-1 networks share. The paper's sizes are the defaults of conf/model/*.yaml.
# The quickstart's stages add their own settings on top: experiment=quickstart_sdf, quickstart_deformation,
# quickstart_diffusion, quickstart_conditional.
defaults:
  - override /dataset: synthetic
  - override /hardware: cpu
model:
  net:
    plane_channels: 32
    plane_resolution: 32
    encoder_hidden: 32
    encoder_blocks: 3
    encoder_unet: false
    encoder_reduce: mean      # faster than max pooling on CPU
trainer:
  last_every_n_epochs: 10      # last.ckpt every 10 epochs (and at the end), not at every one of a few seconds
dataset:
  batch_size: 8
  in_memory: true              # the 192 items read once, not at every access (fourd/config.py)
