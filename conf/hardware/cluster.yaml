# Several nodes under SLURM (Lightning reads the SLURM environment); set num_nodes and devices per node.
accelerator: gpu
devices: 4
strategy: ddp
precision: bf16-mixed
num_nodes: 2
threads: null
