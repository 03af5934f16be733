# Custom data without conversion: one folder per sequence anywhere under data_dir, holding one mesh per frame
# (<sequence>/<frame>.obj or .ply, in any case), every frame with the same vertices in the same order and the same
# face list (fixed topology). Frames are ordered by the numbers in their names, read as decimals (2.obj before
# 10.obj, t0.25 before t0.5); two names with the same numbers (1.obj and 01.obj) are an error. Same checks and
# report as .anime.
#   python -m fourd.pipeline.preprocess dataset=mesh_folder dataset.data_dir=/data/my_meshes
name: mesh_folder
format: mesh_folder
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
