# DDP over gloo with CPU processes (tests and debugging the distributed path without GPUs).
accelerator: cpu
devices: 2
strategy: ddp
precision: 32-true
num_nodes: 1
threads: 1
