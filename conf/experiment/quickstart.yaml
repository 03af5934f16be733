# @package _global_
# CPU-sized networks for the quickstart on the embedded synthetic dataset (minutes, not days).
# The paper's sizes are the defaults of conf/model/*.yaml.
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
    encoder_reduce: mean      # 2x faster than max pooling on CPU
    decoder_layers: 5
    decoder_hidden: 128
dataset:
  batch_size: 8
