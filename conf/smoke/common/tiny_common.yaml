# @package _global_
# smoke=tiny, the settings every stage shares (conf/smoke/tiny.yaml): tiny preprocessing, small batches, one torch
# thread (tensors this small spend more time synchronising threads than computing: a tiny stage-2 run took 25 s with
# 2 threads on a busy 2-core machine, 2.7 s with 1), a log line every step.
hardware:
  threads: 1
dataset:
  preprocess:
    num_vertices: 256
    num_uniform: 2000
    num_surface: 1000
    num_condition_points: 512
    num_input_points: 64
    num_occupancy_points: 1024
  preprocess_workers: 1
  num_workers: 0
  batch_size: 2
  sdf_points_per_item: 256
  occupancy_points_per_item: 256
trainer:
  log_every_n_steps: 1
  val_every_n_epochs: 1
