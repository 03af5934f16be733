# @package _global_
# One stage of the smoke run: tiny networks (smoke=tiny, conf/smoke/tiny.yaml) on the tiny synthetic data, in seconds
# (model=sdf, deformation, or diffusion with model.stage1.*):
#   python train.py experiment=smoke model=deformation
# Run folders go to <paths.output_dir>/smoke/<run_name>/<time>/. The whole quickstart this way, every stage and every
# output in about a minute: python -m fourd.pipeline.quickstart experiment=smoke (conf/quickstart/smoke.yaml).
defaults:
  - override /smoke: tiny
  - override /dataset: synthetic_tiny
output_dir: ${paths.output_dir}/smoke
