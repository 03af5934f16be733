# Several GPU nodes under SLURM, with hydra/launcher=slurm (one task per GPU: ntasks-per-node = devices, which is
# what Lightning's SLURMEnvironment checks) or an sbatch script of your own that runs `srun python train.py ...`
# with --nodes=num_nodes --ntasks-per-node=devices --gpus-per-node=devices.
accelerator: gpu
devices: 4
strategy: ddp
precision: bf16-mixed
num_nodes: 2
threads: null
