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
    ae_channels: [64, 128]     # two stride-2 convs: an 8x8 bottleneck grid (was 4x4 with [64, 128, 128]), latent still
                               # 256; test IoU 0.532 +- 0.026 against 0.483 +- 0.029, Chamfer-L1 0.0244 against 0.0303,
                               # 3 seeds at the quickstart's 120 epochs (README "What the shape targets ask")
  sign_weight: 0.05            # the sign term (fourd/systems/sdf.py): test IoU 0.444 ± 0.007 against 0.282 ± 0.184
                               # without, 3 seeds at 3 CPU-minutes (benchmarks/stage1_screen.py; README)
  bypass_share: 0.5            # staged: half of each shape's SDF points skip the bottleneck at the start, falling to
  bypass_epochs: 60            # none by epoch 60, the AE learning the encoder's planes meanwhile (plane_weight); test
  plane_weight: 0.01           # IoU 0.594 +- 0.018 against 0.548 +- 0.017 (first 12), 0.563 +- 0.002 against 0.507 +-
                               # 0.018 (16 spread), 3 seeds at the quickstart's 120 epochs, last checkpoints, one
                               # machine (README "A staged schedule")
  optimizer:
    lr: 5.0e-4
  scheduler:
    step_size: 60              # halve the learning rate after 1,200 steps
trainer:
  max_epochs: 120              # 2,400 steps, ~6 min on 2 idle cores (denormals flushed, items in memory)
callbacks:
  sdf_meshes:
    every_n_epochs: 40
    resolution: 64
