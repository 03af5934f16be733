# @package _global_
# The quickstart's stage 1b: the deformation representation at CPU sizes (python train.py
# experiment=quickstart_deformation).
defaults:
  - quickstart                 # the CPU-sized tri-plane encoder and MLP (conf/experiment/quickstart.yaml)
  - _self_
  - override /model: deformation
model:
  net:
    num_parts: 16
    latent_dim: 32
    motion_pooling: parts      # follow each part through the vertex correspondences (fourd/nn/deformation.py)
    motion_planes: false       # part statistics alone: 5x cheaper steps, no worse at this budget
    time_frequencies: 4
    skinning_prior: kmeans     # 15 of 16 parts in use, where the plain softmax used 5 (bird: 1); README, stage-1 fidelity
  optimizer:
    lr: 5.0e-4
  scheduler:
    step_size: 60
trainer:
  max_epochs: 100              # 2,000 steps, ~3-4 min on 2 idle cores
callbacks:
  deformation_pictures:
    every_n_epochs: 50
