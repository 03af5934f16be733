# The quickstart (`python -m fourd.pipeline.quickstart [key=value ...]`): every stage on the embedded synthetic
# dataset at CPU sizes, with the closed-form keyframe motion code, not the paper's (docs/fidelity.md), in one run
# folder outputs/quickstart/<time>/:
#   preprocess -> stage 1a (SDF) -> stage 1b (deformation) -> stage 2 (latent diffusion)
#   -> unconditional samples (GLB, rigged GLB, OBJ, .anime, npz, PNG strip, GIF)
#   -> stage 2 conditioned on point clouds -> samples beside their condition points -> a retargeting example
#   -> index.html, the run's gallery.
# Each stage is an ordinary train.py run, composed from conf/train.yaml with the overrides below
# (`python train.py experiment=quickstart_sdf` trains the same SDF stage by hand).
# experiment=smoke: the smoke run, every stage and every output in about a minute (conf/quickstart/smoke.yaml over
# this file; experiment=<name> merges conf/quickstart/<name>.yaml)
experiment: null
# the run folder: <output_dir>/<run_name>/<time>/; output_dir null: paths.output_dir (<project>/outputs, conf/paths/)
output_dir: null
run_name: quickstart
dataset: synthetic
verbose: false     # true: every warning, tip and progress bar of the libraries, unfiltered
progress_lines: 20 # each stage logs a progress line every max_epochs / progress_lines epochs (and at its last)
# which checkpoint of each stage the later stages read: best (the stage's validation monitor) | last
use_checkpoint:
  sdf: last          # val/sdf_l1 (L1 over mostly far-off points) ranks fields poorly (see docs/options.md)
  deformation: best
  diffusion: last    # val/loss (the denoising loss of 10 held-out items) ranks stage-2 checkpoints poorly for
  diffusion_conditional: last  # sampling: its best samples far worse than the last (docs/study.md, 2026-12-18)
# overrides every stage gets (each stage folder keeps its config tree, config_tree.txt: not printed here)
common:
  - hardware.threads=2
  - trainer.progress_bar=false
  - trainer.log_every_n_steps=5
  - print_config=false
# each stage: an experiment config (conf/experiment/quickstart_*.yaml: networks, optimiser, epochs), plus any
# further overrides you add to its list (e.g. sdf: [experiment=quickstart_sdf, trainer.max_epochs=40])
sdf: [experiment=quickstart_sdf]
deformation: [experiment=quickstart_deformation]
diffusion: [experiment=quickstart_diffusion]
conditional:         # stage 2 again, conditioned on frame-0 point clouds, then samples beside their conditions
  enabled: true
  overrides: [experiment=quickstart_conditional]
  num_conditions: 3  # the first test items' condition points
  num_frames: 16
  resolution: 96
  seed: 0
  metric_points: 2048  # points on each frame-0 surface for the Chamfer-L1 to its condition (fourd/eval/condition.py)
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
