# @package _global_
# Stage 1a: the SDF representation (paper Sec. 3.1, appendix): latent 256, tri-plane width 128,
# SDF decoder 9 layers of 512; Adam, batch 4, lr 1e-4 halved every 125 epochs, 2,000 epochs.
model:
  _target_: fourd.systems.sdf.SDFModule
  net:
    _target_: fourd.nn.shape.SDFNet
    latent_dim: 256
    plane_channels: 128
    plane_resolution: 64
    encoder_hidden: 128
    encoder_blocks: 5
    encoder_unet: true
    encoder_reduce: max        # pooling between PointNet blocks (ConvONet: max)
    unet_depth: 4
    unet_base_channels: 32
    ae_channels: [128, 256, 256, 256]
    decoder_layers: 9
    decoder_hidden: 512
    activation: softplus
    softplus_beta: 100.0
    variational: false
    plane_combine: sum        # how the SDF MLP reads the planes: sum (ConvONet, the paper) | concat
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
  kl_weight: 0.0              # weight of the KL term of a variational latent (model.net.variational)
  sign_weight: 0.0             # BCE of sigmoid(-sdf / sign_temperature) vs inside (0: the paper's Eq. 1 alone)
  sign_temperature: 0.01
  plane_weight: 0.0            # decoded planes vs the encoder's (held fixed) while a staged bypass is on
                               # (callbacks.sdf_bypass: fourd/callbacks/bypass.py; off here, the paper)
dataset:
  batch_size: 4
trainer:
  max_epochs: 2000
run_name: sdf
callbacks:
  sdf_meshes:            # validation meshes: val/iou, val/chamfer_l1 and TensorBoard pictures (fourd/callbacks/meshes.py)
    _target_: fourd.callbacks.meshes.SDFMeshes
    every_n_epochs: 25   # 0: never
    resolution: 128      # marching-cubes grid samples per axis
    num_items: 2         # validation items meshed per pass
    chamfer_points: 10000
