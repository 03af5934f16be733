# @package _global_
# The quickstart's stage 1a: the SDF representation at CPU sizes (python train.py experiment=quickstart_sdf).
defaults:
  - quickstart                 # the CPU-sized tri-plane encoder and MLP (conf/experiment/quickstart.yaml)
  - _self_
  - override /model: sdf
model:
  net:
    latent_dim: 256            # the paper's width
    plane_combine: concat      # 1.15x the step cost of sum; see the README for what was measured
    ae_channels: [64, 128, 128]
  optimizer:
    lr: 5.0e-4
  scheduler:
    step_size: 60              # halve the learning rate after 1,200 steps
trainer:
  max_epochs: 90               # 1,800 steps, ~8 min on 2 idle cores (0.26 s a step); the validation SDF L1 of the
                               # 200-epoch run flattened from step 1,800 (README)
callbacks:
  sdf_meshes:
    every_n_epochs: 40
    resolution: 64
