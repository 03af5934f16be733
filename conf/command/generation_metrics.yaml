# Paper Table 1 for a stage-2 (diffusion) run: sample round(multiple x |split|) sequences, decode each with ONE frame-0
# mesh extraction + skinning (timed: the Time column), and score MMD / COV / 1-NNA against the split's sequences.
# Writes metrics.json, table1.md, tensorboard/, memorisation.json + previews and per-sample npz files (resumable with the
# same out) to the run folder.
name: generation_metrics
checkpoint: ???           # stage-2 diffusion run folder or .ckpt
# in a run folder: last | best (val/loss, the denoising loss on the val items, ranks stage-2 checkpoints poorly for
# sampling: docs/study.md, 2026-12-18: stage 2's checkpoint and length)
prefer: last
split: test
# "checkpoint": the dataset config stored in the checkpoint (the split the model was trained beside);
# "config": this run's dataset group (dataset=... on the command line)
reference_dataset: checkpoint
multiple: 1.0             # generate round(multiple x number of references) sequences
num_points: 2048          # surface points per frame, generated and reference
num_frames: null          # null: the references' frame count
resolution: 128           # frame-0 mesh extraction grid
method: hierarchical      # mesh extraction: hierarchical | dense
normalization: paper      # paper | hyperdiffusion | none (fourd.eval.metrics.normalize_sequences)
backend: auto             # Chamfer distances: auto (kdtree on CPU, matmul on CUDA) | kdtree | matmul
chunk_size: null          # sequence pairs per distance batch (null: 256 kdtree; matmul 4 on CPU, 64 on GPU)
max_elements: null        # matmul: distance entries per tile (null: 2**17 on CPU, 2**28 on GPU)
# Memorisation check: each sample's nearest sequence of this split (name, 4D distance) beside the test split's own
# nearest distances to it, in memorisation.json, and memorisation/sample_<i>.png; null skips it. It costs
# (samples + references) x |split| sequence distances.
memorisation_split: train
memorisation_previews: 8  # preview PNGs (sample above its nearest training sequence) for the first this many
sample_batch_size: 16     # latents per diffusion sampling call
sampler:                  # overrides of the model's sampler settings; null keeps the checkpoint's value
  name: null              # ddim | ddpm
  steps: null
  eta: null
  guidance_scale: null
save_meshes: false        # also store every decoded sequence's vertices/faces in its npz (large)
seed: 0
out: null                 # null: the run folder; a folder from an earlier run resumes it
progress: true
