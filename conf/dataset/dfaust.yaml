# D-FAUST registrations (registrations_m.hdf5 / registrations_f.hdf5: datasets '<subject>_<motion>' (6890, 3, T)
# and 'faces'). Point data_dir at their folder. 4D completion as in Occupancy Flow / CaDeX: 17-frame windows,
# 300 points per frame (the same surface points in every frame) with small Gaussian noise, 100,000 uniform
# occupancy points per frame for IoU. Their split: `dataset.split.lists=/data/Humans/D-FAUST` (the folder with
# train.lst / val.lst / test.lst); without it, a seeded split by subject. docs/fidelity.md lists the differences.
name: dfaust
format: dfaust
data_dir: ${oc.env:DFAUST_ROOT,${paths.data_dir}/D-FAUST}
cache_dir: ${dataset.data_dir}/../cache/dfaust
generate: null
preprocess:
  num_frames: 17
  frame_sampling: window
  frame_step: 1
  window_stride: 17
  window_offset: 0
  up_axis: y
  forward_axis: z
  num_vertices: 4096
  num_uniform: 200000
  num_surface: 100000
  num_condition_points: 2048
  num_input_points: 300
  input_noise_std: 0.001
  num_occupancy_points: 100000
split:
  group_by: identity
  lists: null
preprocess_workers: 8
non_watertight: warn
num_workers: 4
sdf_points_per_item: 16384
occupancy_points_per_item: 4096
