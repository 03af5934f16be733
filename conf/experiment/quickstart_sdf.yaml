# @package _global_
# The quickstart's stage 1a: the SDF representation at CPU sizes (python train.py experiment=quickstart_sdf).
# Each setting below and its evidence: docs/options.md.
defaults:
  - quickstart                 # the CPU-sized tri-plane encoder (conf/experiment/quickstart.yaml)
  - _self_
  - override /model: sdf
model:
  net:
    latent_dim: 256            # the paper's width
    decoder_layers: 5          # a CPU-sized SDF MLP
    decoder_hidden: 128
    plane_combine: concat      # the MLP reads the three planes side by side, not summed
    ae_channels: [64, 128]     # two stride-2 convs: an 8x8 bottleneck grid, latent still 256
  sign_weight: 0.05            # the sign term (fourd/systems/sdf.py): thin parts enclose a volume
  plane_weight: 0.01           # the auto-encoder learns the encoder's planes while the bypass is on
  optimizer:
    lr: 5.0e-4
  scheduler:
    step_size: 60              # halve the learning rate after 1,200 steps
trainer:
  max_epochs: 120              # 2,400 steps
callbacks:
  sdf_bypass:                  # staged: half of each shape's SDF points skip the bottleneck at the start, none by epoch 60
    _target_: fourd.callbacks.bypass.BypassSchedule
    share: 0.5
    epochs: 60
  sdf_meshes:
    every_n_epochs: 40
    resolution: 64
