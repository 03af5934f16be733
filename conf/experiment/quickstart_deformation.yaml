# @package _global_
# The quickstart's stage 1b: the deformation representation at CPU sizes (python train.py
# experiment=quickstart_deformation). Each setting below and its evidence: docs/options.md.
defaults:
  - quickstart                 # the CPU-sized tri-plane encoder (conf/experiment/quickstart.yaml)
  - _self_
  - override /model: deformation
  - override /motion: keyframes  # the closed-form code: only the rig learns, and it carries motion far closer
model:
  net:
    num_parts: 16
    skinning_temperature: 0.5     # a sharper skinning softmax: fewer parts blur a still limb
    motion:
      keyframes: 16
      code_sweeps: 2              # the parts' motions refitted to their blend (fourd/ops/parts.py refine_part_motion)
  usage_weight: 0.01              # keeps parts in use: code_sweeps without it collapses the rig to a few parts
  augment_mirror: 0.5             # half the training sequences mirrored left-right (fourd/ops/augment.py)
  optimizer:
    lr: 5.0e-4
  scheduler:
    step_size: 60
trainer:
  max_epochs: 100              # 2,000 steps
callbacks:
  deformation_pictures:
    every_n_epochs: 50
