# Each multirun job as one SLURM job through submitit (pip install -e ".[cluster]"), sized from hardware=...:
#   python train.py -m hydra/launcher=slurm hydra.launcher.partition=gpu hardware=cluster model.optimizer.lr=1e-4,3e-4
# nodes x GPUs come from hardware.num_nodes x hardware.devices, one task per GPU, as Lightning's SLURM environment
# requires (ntasks-per-node = devices); Lightning then reads the ranks from SLURM and starts no processes itself.
defaults:
  - submitit_slurm
partition: null        # the cluster's partition (sinfo lists them)
timeout_min: 1440
nodes: ${hardware.num_nodes}
tasks_per_node: ${hardware.devices}
gpus_per_node: ${hardware.devices}
cpus_per_task: 8
mem_gb: 64
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
