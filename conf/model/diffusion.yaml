# @package _global_
# Stage 2: latent diffusion over z = [s | m] (paper Sec. 3.2): x0 prediction (Eq. 5), cosine schedule,
# DALLE-2-prior-style causal transformer; Adam, batch 16, lr 1e-5, 4,000 epochs.
# Point model.stage1.sdf / model.stage1.deformation at the stage-1 .ckpt files (or run folders: their one best
# checkpoint, or last.ckpt with prefer=last). The stage-1 weights are embedded in every stage-2 checkpoint, and the
# latent layout (shape_dim, num_parts, motion_dim) is read from the stage-1 networks, never stated here.
# task=pointcloud_conditional adds the point-cloud encoder and cross-attention (classifier-free guidance).
model:
  _target_: fourd.systems.diffusion.LatentDiffusionModule
  stage1:
    sdf: ???
    deformation: ???
    prefer: best              # in a run folder: its one best-*.ckpt | last
  latents_file: null          # null: <run folder>/latents.npz
  condition: ${task.condition}
  condition_dropout: 0.1
  prior:
    _target_: fourd.nn.prior.PriorTransformer
    _partial_: true           # completed with the latent layout of the stage-1 networks
    layout: single            # single: the paper's one latent token; tokenised: shape token(s) + one per part
    shape_tokens: 1
    width: 512
    depth: 12
    heads: 8
    cond_dim: ${fourd.condition_dim:${task.condition},${model.condition_encoder.out_dim}}
    dropout: 0.0
  condition_encoder:
    _target_: fourd.nn.condition.PointCloudEncoder
    out_dim: 256
    num_tokens: 32
    hidden: 128
  diffusion:
    _target_: fourd.diffusion.GaussianDiffusion
    schedule: cosine
    objective: x0
    num_train_timesteps: 1000
    clip_x0: null
  sampler:
    name: ddim
    steps: 50
    eta: 0.0
    guidance_scale: 1.0
  optimizer:
    _target_: torch.optim.Adam
    _partial_: true
    lr: 1.0e-5
    fused: true              # one kernel for the whole update (CPU and CUDA): the same Adam, faster (docs/training.md)
  scheduler: null
dataset:
  batch_size: 16
trainer:
  max_epochs: 4000
run_name: diffusion
callbacks:
  diffusion_samples:     # TensorBoard: samples of the prior decoded by the frozen stage 1 (fourd/callbacks/pictures.py)
    _target_: fourd.callbacks.pictures.DiffusionSamples
    every_n_epochs: 100  # 0: never
    num_samples: 2
    resolution: 64
    frames: 6
