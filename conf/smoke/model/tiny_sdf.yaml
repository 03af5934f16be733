# @package _global_
# smoke=tiny for model=sdf (conf/smoke/tiny.yaml): a 29 K-parameter SDF network.
model:
  net:
    plane_channels: 8
    plane_resolution: 8
    encoder_hidden: 16
    encoder_blocks: 2
    encoder_unet: false
    latent_dim: 16
    ae_channels: [16]
    decoder_layers: 3
    decoder_hidden: 32
trainer:
  max_epochs: 50
callbacks:
  sdf_meshes:
    every_n_epochs: 100      # at the first validation only (a tiny run has a few epochs)
    resolution: 16
    chamfer_points: 500
