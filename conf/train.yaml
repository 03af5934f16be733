# Root of train.py:  python train.py model=sdf|deformation|diffusion dataset=... task=... hardware=...
defaults:
  - train_schema
  - _self_
  - paths: default        # where data and run folders live, whatever the working directory (conf/paths/)
  - dataset: synthetic
  - task: unconditional
  - hardware: cpu
  - model: sdf            # each model file states its paper batch size (dataset.batch_size)
  - logger: tensorboard   # tensorboard | csv | wandb | many (tensorboard + csv); a list: logger=[csv,wandb]
  - callbacks: default    # best checkpoint, lr monitor, progress bar; callbacks=[default,ema,early_stopping]
  - smoke: null           # smoke=tiny: tiny data, networks and epochs on top of any experiment (conf/smoke/tiny.yaml)
  - experiment: null
  - hparams_search: null  # an Optuna sweep: hparams_search=sdf_optuna (pip install -e ".[sweep]")
  # smoke=tiny's settings, after the experiment's so that they win: the shared ones, then those of the model and of
  # its motion code (with smoke=null these name no file)
  - optional smoke/common: ${smoke}_common
  - optional smoke/model: ${smoke}_${model}
  - optional smoke/motion: ${smoke}_${oc.select:motion,none}
  - optional local: default   # your own defaults: conf/local/default.yaml (`# @package _global_`; git-ignored)
  - debug: null           # debug=fast_dev_run | overfit | limit | profiler: no loggers, in <paths.output_dir>/debug/

seed: 0
output_dir: ${paths.output_dir}
# labels of the run: in config.yaml, the loggers' hyperparameters and wandb's tags (tags=[baseline,cpu])
tags: []
# resume: "last" (newest run folder of this run_name with a last.ckpt), a run folder, or a .ckpt file
ckpt_path: null
# the metric train.py returns for Hydra sweepers (and TensorBoard's hp_metric); null: the model's validation metric
optimized_metric: null
train:
  test_after_fit: false   # then trainer.test on the test split (best checkpoint): test/<metric> in the loggers
print_config: true        # print the composed config as a tree (always saved as <run folder>/config_tree.txt)
verbose: false            # true: every warning, tip and progress bar of the libraries, unfiltered

# caps on what a file or a setting could make unbounded (fourd.config.LimitsConfig); a refusal names the key
limits:
  checkpoint_gib: 4.0      # a checkpoint unpacking to more is refused before it is read
  resolution: 1024         # marching-cubes samples per axis
  frames: 10000            # frames of a generated / retargeted / resampled sequence
  points: 50000000         # points per frame or per shape a command draws or reads
  sampler_steps: 100000    # diffusion sampler steps
  latent_abs: 1.0e4        # largest |value| of a latent read from a file

# run folders: <output_dir>/<run_name>/<time>, with _1, _2, ... when a run started in the same second has that one;
# a resume of a run folder's checkpoint (ckpt_path=last, a run folder, its checkpoints/*.ckpt) runs in that folder,
# its Hydra files in .hydra/resumed-<time>/ and its log appended to the folder's train.log
hydra:
  run:
    dir: ${fourd.run_dir:${output_dir},${run_name},${oc.select:ckpt_path,null}}
  sweep:
    dir: ${fourd.sweep_dir:${output_dir}/multirun,${run_name}}
    subdir: ${hydra.job.num}
  output_subdir: ${fourd.hydra_subdir:${output_dir},${run_name},${oc.select:ckpt_path,null}}
  job:
    chdir: false
  # alembic (imported with Optuna) logs its plugins at INFO; shown with verbose=true
  hydra_logging:
    loggers:
      alembic:
        level: ${fourd.library_log_level:${verbose}}
  job_logging:
    loggers:
      alembic:
        level: ${fourd.library_log_level:${verbose}}
