# @package _global_
# The quickstart's stage 2: unconditional latent diffusion at CPU sizes. The quickstart adds model.stage1.* (its
# stage-1 checkpoints; the latent sizes are read from those networks).
defaults:
  - _self_
  - override /model: diffusion
  - override /dataset: synthetic
  - override /hardware: cpu
model:
  prior:
    layout: tokenised          # one token per part: better MMD / COV than one latent token (docs/options.md)
    width: 128
    depth: 4
    heads: 4
  optimizer:
    lr: 5.0e-4
  sampler:
    steps: 50
dataset:
  batch_size: 16
trainer:
  max_epochs: 200              # 2,000 steps: the samples of epoch 200 score as well as those of 400 (MMD / COV / 1-NNA,
                               # docs/study.md, 2026-12-18: stage 2's length and checkpoint)
  val_every_n_epochs: 50
  last_every_n_epochs: 10
callbacks:
  diffusion_samples:
    every_n_epochs: 1          # previews at every validation pass
