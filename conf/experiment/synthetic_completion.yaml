# @package _global_
# 4D completion on the embedded synthetic humanoids at CPU sizes (same pipeline as dfaust_completion).
defaults:
  - override /dataset: synthetic_humans
  - override /task: completion
  - override /hardware: cpu
model:
  net:
    plane_channels: 32
    plane_resolution: 32
    encoder_hidden: 32
    encoder_blocks: 3
    encoder_unet: false
    decoder_layers: 5
    decoder_hidden: 128
dataset:
  batch_size: 8
