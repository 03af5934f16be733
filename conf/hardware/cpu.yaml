accelerator: cpu
devices: 1
strategy: auto
precision: 32-true
num_nodes: 1
threads: null
