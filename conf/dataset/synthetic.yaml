# The embedded synthetic animals (DeformingThings4D layout: animals/<id>_<motion>/<id>_<motion>.anime).
# Generated into data_dir on first use. Quickstart sizes, small enough for a CPU; the paper's preprocessing
# sizes are in deformingthings4d.yaml: `dataset=deformingthings4d dataset.data_dir=<synthetic set>` trains on
# the synthetic animals at paper scale (python -m fourd.data.synthetic --preset dt4d writes a paper-sized one).
name: synthetic
format: anime
data_dir: ${paths.data_dir}/synthetic
subsets: [animals]
cache_dir: ${paths.data_dir}/cache/synthetic
generate:
  preset: quickstart
  seed: 0
  animals: true
  humans: false
preprocess:
  num_frames: 16
  frame_sampling: even
  num_vertices: 512
  num_uniform: 16384
  num_surface: 8192
  surface_noise_std: [0.01, 0.001]
  num_condition_points: 2048
  num_input_points: 300
  num_occupancy_points: 4096
split:
  group_by: sequence
preprocess_workers: 2
non_watertight: warn
sdf_points_per_item: 2048
occupancy_points_per_item: 2048
