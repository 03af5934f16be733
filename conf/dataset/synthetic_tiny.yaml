# The synthetic generator's tiny preset (fourd/data/synthetic/config.py): 10 animals of 8 to 12 frames, generated
# into its own folder on first use; the smoke run's data (experiment=smoke). Its split leaves 3 sequences to test,
# enough for the quickstart's retargeting and conditional samples.
defaults:
  - synthetic
  - _self_
name: synthetic_tiny
data_dir: ${paths.data_dir}/synthetic_tiny
cache_dir: ${paths.data_dir}/cache/synthetic_tiny
generate:
  preset: tiny
preprocess:
  num_frames: 8          # the tiny preset's shortest sequence
split:
  train: 0.6
  val: 0.1
  test: 0.3
