# Multirun jobs as local processes through submitit (pip install -e ".[cluster]"):
#   python train.py -m hydra/launcher=local model.optimizer.lr=1e-4,3e-4
defaults:
  - submitit_local
timeout_min: 1440
gpus_per_node: 0       # set to hardware.devices for GPU jobs
tasks_per_node: 1
cpus_per_task: 2
mem_gb: 8
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
