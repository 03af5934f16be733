# Custom data without conversion: one <sequence>.npz per sequence anywhere under data_dir, with arrays
# vertices (T, N, 3) float and faces (F, 3) integer (np.savez; no pickles). Same checks and report as .anime.
#   python -m fourd.pipeline.preprocess dataset=npz dataset.data_dir=/data/my_sequences
# Sequences are named by file stem; "<identity>_<motion>" names let split.group_by=identity keep an identity together.
name: npz
format: npz
data_dir: ???
subsets: null
cache_dir: ${dataset.data_dir}/../cache/${dataset.name}
generate: null
preprocess:
  num_frames: 16
  frame_sampling: even
  up_axis: y
  forward_axis: z
  num_vertices: 4096
  num_uniform: 200000
  num_surface: 100000
  num_condition_points: 2048
  num_input_points: 300
  num_occupancy_points: 10000
split:
  group_by: sequence
preprocess_workers: 4
# a mesh that is not watertight (holes, open borders) has no clear SDF inside: warn (logged with its
# boundary-edge count, listed in report.json) or refuse (skipped)
non_watertight: warn
num_workers: 2
sdf_points_per_item: 16384
occupancy_points_per_item: 4096
