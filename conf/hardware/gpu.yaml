# One GPU, bf16 mixed precision (Ampere or newer; use precision=16-mixed on older cards).
accelerator: gpu
devices: 1
strategy: auto
precision: bf16-mixed
num_nodes: 1
threads: null
