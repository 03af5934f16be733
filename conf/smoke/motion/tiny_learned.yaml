# @package _global_
# smoke=tiny for motion=learned (conf/smoke/tiny.yaml): an 8-wide motion code, a 3-layer transformation decoder.
model:
  net:
    motion:
      latent_dim: 8
      decoder_layers: 3
      decoder_hidden: 32
