# @package _global_
# The quickstart's stage 2 again, conditioned on frame-0 point clouds: the unconditional stage's settings, then these.
defaults:
  - quickstart_diffusion
  - _self_
  - override /task: pointcloud_conditional
model:
  prior:
    layout: single             # the paper's one latent token: cheaper than the tokenised layout (docs/options.md)
trainer:
  max_epochs: 50               # the point-cloud encoder makes every step far dearer
  val_every_n_epochs: 25
run_name: diffusion_conditional
