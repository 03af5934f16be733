# The quickstart (`python -m fourd.pipeline.quickstart [key=value ...]`): the whole method on the embedded
# synthetic dataset at CPU sizes, in one run folder outputs/quickstart/<time>/:
#   preprocess -> stage 1a (SDF) -> stage 1b (deformation) -> stage 2 (latent diffusion)
#   -> unconditional samples (GLB / OBJ / .anime / npz, PNG strip, GIF)
#   -> stage 2 conditioned on point clouds -> samples beside their condition points -> a retargeting example.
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
  - trainer.max_epochs=120            # 2,400 steps: a 200-epoch run's best validation epoch was 103
  - model.mesh_every_n_epochs=40
  - model.mesh_resolution=64
  - model.net.latent_dim=256           # the paper's width
  - model.net.plane_combine=concat     # 1.15x the step cost of sum; see README for what was measured
  - "model.net.ae_channels=[64,128,128]"
  - model.optimizer.lr=5.0e-4
  - model.scheduler.step_size=80
deformation:
  - model=deformation
  - experiment=quickstart
  - trainer.max_epochs=200            # 4,000 steps
  - model.image_every_n_epochs=50
  - model.net.num_parts=16
  - model.net.latent_dim=32
  - model.net.motion_pooling=parts     # follow each part through the vertex correspondences (fourd/nn/deformation.py)
  - model.net.motion_planes=false      # part statistics alone: 5x cheaper steps, no worse at this budget
  - model.net.time_frequencies=4
  - model.optimizer.lr=5.0e-4
  - model.scheduler.step_size=100
diffusion:
  - model=diffusion
  - trainer.max_epochs=1000           # 10,000 steps, ~4 minutes
  - trainer.val_every_n_epochs=50
  - dataset.batch_size=16
  - model.prior.layout=tokenised       # one token per part: better MMD / COV than one latent token (README)
  - model.prior.width=128
  - model.prior.depth=4
  - model.prior.heads=4
  - model.optimizer.lr=5.0e-4
  - model.sample_every_n_epochs=1      # previews at every validation pass
  - model.sampler.steps=50
conditional:         # stage 2 again, conditioned on frame-0 point clouds, then samples beside their conditions
  enabled: true
  overrides:         # added to the diffusion overrides above
    - task=pointcloud_conditional
    - run_name=diffusion_conditional
    - model.prior.layout=single      # the paper's one latent token: half the cost of the tokenised layout
    - trainer.max_epochs=150         # the point-cloud encoder makes steps ~10x dearer: ~5 minutes
    - trainer.val_every_n_epochs=25
  num_conditions: 3  # the first test items' condition points
  num_frames: 16
  resolution: 96
  seed: 0
samples:
  num_samples: 6
  num_frames: 16
  resolution: 96
  seed: 0
  formats: [glb, rigged_glb, obj, anime, npz]
retarget:
  split: test
  motion: biped003_walk2                  # this sequence's motion goes onto the shapes below
  shapes: [biped001_walk2, biped004_idle]  # two other identities (their frame-0 meshes)
  resolution: 96
