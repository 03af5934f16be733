# The embedded synthetic humanoids (one D-FAUST registrations hdf5: humans/registrations.hdf5, one face list
# for all subjects). 17-frame windows for 4D completion, as on D-FAUST. Quickstart sizes.
name: synthetic_humans
format: dfaust
data_dir: ${paths.data_dir}/synthetic
cache_dir: ${paths.data_dir}/cache/synthetic_humans
generate:
  preset: quickstart
  seed: 0
  animals: false
  humans: true
preprocess:
  num_frames: 17
  frame_sampling: window
  frame_step: 1
  window_stride: 8
  num_vertices: 1024
  num_uniform: 16384
  num_surface: 8192
  num_condition_points: 2048
  num_input_points: 300
  input_noise_std: 0.001
  num_occupancy_points: 8192
split:
  group_by: sequence
preprocess_workers: 2
non_watertight: warn
sdf_points_per_item: 4096
occupancy_points_per_item: 2048
