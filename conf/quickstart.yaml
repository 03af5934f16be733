# The quickstart (`python -m fourd.pipeline.quickstart [key=value ...]`): the whole method on the embedded
# synthetic dataset at CPU sizes, in one run folder outputs/quickstart/<time>/:
#   preprocess -> stage 1a (SDF) -> stage 1b (deformation) -> stage 2 (latent diffusion)
#   -> unconditional samples (GLB / OBJ / .anime / npz, PNG strip, GIF) -> a retargeting example.
# Each stage is an ordinary train.py run, composed from conf/train.yaml with the overrides below.
output_dir: outputs
dataset: synthetic
# overrides every stage gets
common:
  - hardware.threads=2
  - trainer.progress_bar=false
  - trainer.log_every_n_steps=5
sdf:
  - model=sdf
  - experiment=quickstart     # CPU-sized stage-1 networks (conf/experiment/quickstart.yaml)
  - trainer.max_epochs=120
  - model.mesh_every_n_epochs=30
  - model.mesh_resolution=64
  - model.net.latent_dim=128
  - "model.net.ae_channels=[64,128,128]"
  - model.optimizer.lr=5.0e-4
  - model.scheduler.step_size=50
deformation:
  - model=deformation
  - experiment=quickstart
  - trainer.max_epochs=80
  - model.image_every_n_epochs=20
  - model.net.num_parts=16
  - model.net.latent_dim=32
  - model.optimizer.lr=5.0e-4
  - model.scheduler.step_size=40
diffusion:
  - model=diffusion
  - trainer.max_epochs=300
  - trainer.val_every_n_epochs=25
  - dataset.batch_size=16
  - model.prior.width=128
  - model.prior.depth=4
  - model.prior.heads=4
  - model.optimizer.lr=5.0e-4
  - model.sample_every_n_epochs=1      # previews at every validation pass (every 25 epochs)
  - model.sampler.steps=50
samples:
  num_samples: 6
  num_frames: 16
  resolution: 96
  seed: 0
  formats: [glb, obj, anime, npz]
retarget:
  motion_item: 0      # index into the test split: its motion goes onto two other shapes
  shape_items: [1, 2]
  resolution: 96
