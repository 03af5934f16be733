# Root of train.py:  python train.py model=sdf|deformation|diffusion dataset=... task=... hardware=...
defaults:
  - train_schema
  - _self_
  - dataset: synthetic
  - task: unconditional
  - hardware: cpu
  - model: sdf            # each model file states its paper batch size (dataset.batch_size)
  - logger: tensorboard   # tensorboard | csv | wandb | many (tensorboard + csv); a list: logger=[csv,wandb]
  - callbacks: default    # best checkpoint, lr monitor, progress bar; callbacks=[default,ema,early_stopping]
  - experiment: null
  - hparams_search: null  # an Optuna sweep: hparams_search=sdf_optuna (pip install -e ".[sweep]")
  - debug: null

seed: 0
output_dir: outputs
# resume: "last" (newest run folder of this run_name with a last.ckpt), a run folder, or a .ckpt file
ckpt_path: null
# the metric train.py returns for Hydra sweepers (and TensorBoard's hp_metric); null: the model's validation metric
optimized_metric: null

# caps on what a file or a setting could make unbounded (fourd.config.LimitsConfig); a refusal names the key
limits:
  checkpoint_gib: 4.0      # a checkpoint unpacking to more is refused before it is read
  resolution: 1024         # marching-cubes samples per axis
  frames: 10000            # frames of a generated / retargeted / resampled sequence
  points: 50000000         # points per frame or per shape a command draws or reads
  sampler_steps: 100000    # diffusion sampler steps
  latent_abs: 1.0e4        # largest |value| of a latent read from a file

# run folders: <output_dir>/<run_name>/<time>, with _1, _2, ... when a run started in the same second has that one
hydra:
  run:
    dir: ${fourd.run_dir:${output_dir},${run_name}}
  sweep:
    dir: ${fourd.sweep_dir:${output_dir}/multirun,${run_name}}
    subdir: ${hydra.job.num}
  job:
    chdir: false
