# @package _global_
# smoke=tiny for model=diffusion (conf/smoke/tiny.yaml): a 2-layer prior 32 wide, a 4-step sampler; with
# task=pointcloud_conditional a 4-token point-cloud encoder.
model:
  prior:
    width: 32
    depth: 2
    heads: 2
  condition_encoder:
    out_dim: 16
    num_tokens: 4
    hidden: 16
  sampler:
    steps: 4
trainer:
  max_epochs: 50
callbacks:
  diffusion_samples:
    every_n_epochs: 100      # at the first validation only (a tiny run has a few epochs)
    resolution: 16
