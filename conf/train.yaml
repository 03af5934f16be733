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

hydra:
  run:
    dir: ${output_dir}/${run_name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${output_dir}/multirun/${run_name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
