# @package _global_
# Stage 1b: the neural deformation representation (paper Sec. 3.1, appendix): K = 40 parts, motion
# feature 64 per part, tri-plane width 128, transformation decoder 9 layers of 512; correspondence loss
# with the L2 norm; Adam, batch 4, lr 1e-4 halved every 125 epochs, 2,000 epochs.
# The motion code is the config group motion (conf/motion/): learned (the paper) | keyframes.
defaults:
  - /motion: learned
  - _self_
model:
  _target_: fourd.systems.deformation.DeformationModule
  net:
    _target_: fourd.nn.deformation.DeformationNet
    num_parts: 40
    plane_channels: 128        # the tri-plane encoder settings, shared by the skinning predictor and the learned code
    plane_resolution: 64
    encoder_hidden: 128
    encoder_blocks: 5
    encoder_unet: true
    encoder_reduce: max        # pooling between PointNet blocks (ConvONet: max)
    unet_depth: 4
    unet_base_channels: 32
    classifier_hidden: [256, 128]
    skinning: lbs              # lbs (the paper) | dqs
    skinning_temperature: 1.0  # the skinning softmax reads logits / temperature (1: the paper)
  input_key: ${task.input_key}
  optimizer:
    _target_: torch.optim.Adam
    _partial_: true
    lr: 1.0e-4
    fused: true              # one kernel for the whole update (CPU and CUDA): the same Adam, faster (docs/training.md)
  scheduler:
    _target_: torch.optim.lr_scheduler.StepLR
    _partial_: true
    step_size: 125
    gamma: 0.5
  norm_order: 2
  augment_mirror: 0.0          # training: probability of a sequence's left-right mirror image, x -> -x (0: the paper)
  usage_weight: 0.0            # weight of log K - H(mean part usage), pulls weight onto unused parts (0: the paper's Eq. 4)
  teacher_weight: 0.0          # the keyframe poses as a teacher of the learned motion code (0: the paper's Eq. 4 alone)
  rig_through: code            # the rig learns through: code (the paper's Eq. 4) | poses (Eq. 4 on each part's Kabsch pose;
                               # the learned code then learns on the rig held fixed; fourd/systems/deformation.py)
  closed_form_sweeps: 2        # refitting passes of the closed-form poses (fourd/ops/parts.py refine_part_motion)
dataset:
  batch_size: 4
trainer:
  max_epochs: 2000
run_name: deformation
callbacks:
  deformation_pictures:  # TensorBoard: a validation sequence skinned beside its ground truth, the skinning weights
    _target_: fourd.callbacks.pictures.DeformationPictures
    every_n_epochs: 25   # 0: never
    frames: 6
