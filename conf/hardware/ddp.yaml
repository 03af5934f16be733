# All GPUs of one machine with DistributedDataParallel.
accelerator: gpu
devices: -1
strategy: ddp
precision: bf16-mixed
num_nodes: 1
threads: null
