# @package _global_
# 4D completion on the embedded synthetic humanoids with CPU-sized tri-plane encoders (same pipeline as
# dfaust_completion; the MLPs keep the paper's sizes: each network names its own, model.net.* / model.net.motion.*).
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
dataset:
  batch_size: 8
