# Root of evaluate.py:  python evaluate.py command=<name> command.<option>=...
# Each command is conf/command/<name>.yaml, run by fourd.pipeline.commands.<name>.run(cfg, run_dir);
# results (meshes, GLBs, previews, metrics.json, tables) go to outputs/<run_name>/<time>/.
defaults:
  - evaluate_schema
  - _self_
  - dataset: synthetic
  - hardware: cpu            # commands run on hardware.accelerator: cpu | gpu | auto
  - command: encode
  - experiment: null

seed: 0
output_dir: outputs
run_name: evaluate-${command.name}

hydra:
  run:
    dir: ${output_dir}/${run_name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${output_dir}/multirun/${run_name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
