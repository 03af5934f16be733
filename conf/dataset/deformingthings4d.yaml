# DeformingThings4D as downloaded: point data_dir at the folder that holds animals/ (and humanoids/), e.g.
# `dataset.data_dir=/data/DeformingThings4D`; sequences are animals/<id>_<action>/<id>_<action>.anime.
# Only animals/ by default (the paper's 1,772 sequences); `dataset.subsets=[animals,humanoids]` adds the humanoids
# (a different split and test set). Paper preprocessing: 16 frames sampled evenly, 4,096 vertices,
# 200,000 uniform + 2 x 100,000 near-surface SDF samples of frame 0, 2,048 condition points; 80/5/15 seeded split.
name: deformingthings4d
format: anime
data_dir: ${oc.env:DT4D_ROOT,${paths.data_dir}/DeformingThings4D}
subsets: [animals]
cache_dir: ${dataset.data_dir}/../cache/deformingthings4d
generate: null
preprocess:
  num_frames: 16
  frame_sampling: even
  # the source's axes, rotated onto +y up / +z forward (the synthetic set's); check the preview strip of
  # `python -m fourd.pipeline.preprocess` and set e.g. up_axis=z forward_axis=-y if the animals lie on their side
  up_axis: y
  forward_axis: z
  num_vertices: 4096
  num_uniform: 200000
  num_surface: 100000
  surface_noise_std: [0.01, 0.001]
  num_condition_points: 2048
  num_input_points: 300
  num_occupancy_points: 10000
split:
  train: 0.8
  val: 0.05
  test: 0.15
  group_by: sequence
preprocess_workers: 8
non_watertight: warn
num_workers: 4
sdf_points_per_item: 16384
occupancy_points_per_item: 4096
