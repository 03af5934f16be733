# @package _global_
# Stage 1b: the neural deformation representation (paper Sec. 3.1, appendix): K = 40 parts, motion
# feature 64 per part, tri-plane width 128, transformation decoder 9 layers of 512; correspondence loss
# with the L2 norm; Adam, batch 4, lr 1e-4 halved every 125 epochs, 2,000 epochs.
model:
  _target_: fourd.systems.deformation.DeformationModule
  net:
    _target_: fourd.nn.deformation.DeformationNet
    num_parts: 40
    latent_dim: 64
    motion_code: learned       # learned (the paper: g_m, g_trans) | rigid_keyframes (closed form: each part's Kabsch motion at keyframes; latent_dim = 6 * keyframes)
    keyframes: 16              # rigid_keyframes only: keyframe count
    code_sweeps: 0             # rigid_keyframes only: passes that refit the parts' motions to their blend (fourd/ops/parts.py refine_part_motion; 0: each part's own Kabsch fit)
    plane_channels: 128
    plane_resolution: 64
    encoder_hidden: 128
    encoder_blocks: 5
    encoder_unet: true
    encoder_reduce: max        # pooling between PointNet blocks (ConvONet: max)
    unet_depth: 4
    unet_base_channels: 32
    classifier_hidden: [256, 128]
    gru_layers: 1
    motion_encoder: gru        # gru (the paper: the last hidden state over the T frames) | mlp (flattened frames)
    motion_frames: 16          # mlp only: frames resampled evenly to this count before flattening
    motion_hidden: [256, 256]  # mlp only: hidden widths
    decoder_layers: 9
    decoder_hidden: 512
    decoder_init: default      # transformation MLP initialisation: default (PyTorch's) | kaiming (fourd/nn/init.py)
    skinning: lbs
    skinning_temperature: 1.0  # the skinning softmax reads logits / temperature (1: the paper)
    skinning_prior: none       # none (the paper) | kmeans: logits + a pull towards k-means clusters of the rest vertices
    kmeans_iters: 10           # Lloyd iterations of the kmeans prior
    motion_pooling: centers    # the paper: frame-t planes sampled at the rest centres; "parts": see fourd/nn/deformation.py
    part_features: moments     # parts pooling only: moments (centroid, cross-covariance) | rigid (Kabsch motion per frame)
    motion_planes: true        # parts pooling only: false = no per-frame tri-plane encoder, part statistics alone
    time_frequencies: 0        # sin/cos pairs of t for the transformation decoder (0: t alone, the paper)
  input_key: ${task.input_key}
  optimizer:
    _target_: torch.optim.Adam
    _partial_: true
    lr: 1.0e-4
  scheduler:
    _target_: torch.optim.lr_scheduler.StepLR
    _partial_: true
    step_size: 125
    gamma: 0.5
  norm_order: 2
  part_rigid_weight: 0.0       # weight of each part's own unblended rigid-fit error (fourd/ops/lbs.py part_rigid_residual; 0: the paper)
  item_scale: none             # none (the paper's Eq. 4) | articulation: each sequence's error / what no rigid motion of the whole body explains (fourd/systems/deformation.py)
  item_scale_floor: 0.005      # floor of that divisor
  augment_mirror: 0.0          # training: probability of a sequence's left-right mirror image, x -> -x (0: the paper)
  augment_yaw: 0.0             # training: each sequence turned about +y by up to this many degrees (0: the paper)
  usage_weight: 0.0            # weight of log K - H(mean part usage), pulls weight onto unused parts (0: the paper's Eq. 4)
dataset:
  batch_size: 4
trainer:
  max_epochs: 2000
run_name: deformation
callbacks:
  deformation_pictures:  # TensorBoard: a validation sequence skinned beside its ground truth, the skinning weights
    _target_: fourd.io.callbacks.DeformationPictures
    every_n_epochs: 25   # 0: never
    frames: 6
