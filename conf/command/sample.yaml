# Generate 4D shapes from a stage-2 checkpoint (paper Sec. 3.2, Eq. 6): unconditional, or conditioned on point clouds
# when the checkpoint was trained with task=pointcloud_conditional (the checkpoint decides).
name: sample
checkpoint: ???           # diffusion run folder or a .ckpt file
prefer: last              # in a run folder: last | best (its val/loss ranks stage-2 checkpoints poorly for sampling)
num_samples: 4            # per condition when conditional
batch_size: 4             # latents sampled together; batch b uses seed + b
num_frames: 16            # any T: frames at t = linspace(0, 1, T)
resolution: 128           # marching-cubes grid samples per axis
method: hierarchical      # hierarchical | dense extraction
mode: ours                # ours: one extraction per sequence | per_frame: timing baseline only
batch_points: 65536       # SDF points per network call
precision: fp32           # fp32 | bf16 | fp16 (CUDA) for the field evaluation
seed: 0
sampler:                  # null: the checkpoint's own setting
  name: null              # ddpm | ddim
  steps: null
  eta: null
  guidance_scale: null    # classifier-free guidance (conditional checkpoints)
condition: null           # null | test_split | a .ply/.xyz/.npy/.obj/.npz point cloud or mesh file
num_conditions: 4         # test_split: the first this many test items
condition_points: 2048    # points of a condition file (surface samples of a mesh, subsample of a cloud; a cloud with
                          # fewer points is resampled with repetition, with a warning)
condition_metric_points: 2048   # conditional: points on each sample's frame-0 surface for its Chamfer-L1 to the
                                # condition (condition_chamfer_l1; fourd/eval/condition.py)
condition_references: true      # conditional: also that figure for the model's unconditional output (guidance 0, same
                                # seed) and the stage-1 reconstruction of each test_split item (summary.json)
box_size: 0.9             # condition files are normalised like the training data: largest side -> box_size
dataset_source: config    # test_split items from: config (evaluate's dataset=...) | checkpoint (its training dataset)
formats: [glb, rigged_glb, obj, anime, npz]   # rigged_glb: a glTF skin, one joint per part (Blender: an armature)
subdir: samples           # exports go to <run folder>/<subdir>/
fps: 10
preview_frames: 6
preview_size: 160
