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
    motion_code: rigid_keyframes  # each part's Kabsch motion at 16 keyframes: correspondence 0.011 against the learned
    keyframes: 16                 # code's 0.056 (3 seeds, README "The closed-form motion code"); only the rig learns
    latent_dim: 96                # 6 * keyframes
    skinning_temperature: 0.5     # a sharper skinning softmax; with augment_mirror below, first 12 test items: in-place
                                  # 0.410 +- 0.006 x still against 0.443 +- 0.007, correspondence 0.0093 +- 0.0002
                                  # against 0.0098 +- 0.0004; 16 spread: in-place 0.289 +- 0.006 against 0.321 +- 0.013;
                                  # 3 seeds at the quickstart's 100 epochs (README "Session 11")
    skinning_prior: none          # the k-means prior clusters whichever point set it is given, so a subsample and its
                                  # full mesh get different parts: the code of one then moves the wrong parts of the other
    code_sweeps: 2                # the parts' motions refitted to their blend (fourd/ops/parts.py refine_part_motion);
                                  # with usage_weight below: test correspondence 0.0095 +- 0.0007 against 0.0121 +-
                                  # 0.0002, in-place 0.44 +- 0.01 against 0.59 +- 0.02 x still, 3 seeds at the quickstart's
                                  # 100 epochs (README "The rig holds the articulation back")
  usage_weight: 0.01              # keeps parts in use: code_sweeps without it collapsed the rig to 3 parts
  augment_mirror: 0.5             # half the training sequences mirrored left-right (fourd/ops/augment.py)
  optimizer:
    lr: 5.0e-4
  scheduler:
    step_size: 60
trainer:
  max_epochs: 100              # 2,000 steps, ~3-4 min on 2 idle cores
callbacks:
  deformation_pictures:
    every_n_epochs: 50
