# Root of evaluate.py:  python evaluate.py command=<name> command.<option>=...
# Each command is conf/command/<name>.yaml, run by fourd.pipeline.commands.<name>.run(cfg, run_dir);
# results (meshes, GLBs, previews, metrics.json, tables) go to <paths.output_dir>/evaluate-<name>/<time>/.
defaults:
  - evaluate_schema
  - _self_
  - paths: default           # where data and run folders live, whatever the working directory (conf/paths/)
  - dataset: synthetic
  - hardware: cpu            # commands run on hardware.accelerator: cpu | gpu | auto
  - command: null            # required: command=<name>, one of conf/command/
  - experiment: null

seed: 0
output_dir: ${paths.output_dir}
run_name: evaluate-${oc.select:command.name,none}
verbose: false            # true: every warning, tip and progress bar of the libraries, unfiltered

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
