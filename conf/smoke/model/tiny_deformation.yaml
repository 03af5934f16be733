# @package _global_
# smoke=tiny for model=deformation (conf/smoke/tiny.yaml): the rig at tiny sizes, 4 parts; the motion code's own
# sizes are in conf/smoke/motion/.
model:
  net:
    num_parts: 4
    plane_channels: 8
    plane_resolution: 8
    encoder_hidden: 16
    encoder_blocks: 2
    encoder_unet: false
    classifier_hidden: [16]
trainer:
  max_epochs: 20
callbacks:
  deformation_pictures:
    every_n_epochs: 100      # at the first validation only (a tiny run has a few epochs)
