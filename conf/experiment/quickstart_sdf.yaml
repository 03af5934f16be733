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
  sign_weight: 0.05            # the sign term (fourd/systems/sdf.py): test IoU 0.444 ± 0.007 against 0.282 ± 0.184
                               # without, 3 seeds at 3 CPU-minutes (benchmarks/stage1_screen.py; README)
  optimizer:
    lr: 5.0e-4
  scheduler:
    step_size: 60              # halve the learning rate after 1,200 steps
dataset:
  sdf_points_per_item: 1024    # 0.72x the step cost of 2,048: test IoU 0.466 ± 0.008 against 0.395 ± 0.051 at equal
                               # CPU time, 3 seeds (benchmarks/stage1_screen.py sdf; README)
trainer:
  max_epochs: 160              # 3,200 steps, the time 120 epochs of 2,048 points took (~8 min with data generation)
callbacks:
  sdf_meshes:
    every_n_epochs: 40
    resolution: 64
