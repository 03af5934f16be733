# @package _global_
# Point-cloud-conditional 4D generation on DeformingThings4D animals (paper Sec. 4.3): the diffusion prior is
# conditioned on 2,048 surface points of each sequence's first frame; data, split and optimisation as in
# experiment=dt4d_unconditional (the stage-1 runs can be shared: only the diffusion stage differs).
#   python train.py experiment=dt4d_pointcloud_conditional model=diffusion dataset.data_dir=/data/DeformingThings4D \
#       model.stage1.sdf=<sdf run> model.stage1.deformation=<deformation run>
defaults:
  - override /dataset: deformingthings4d
  - override /task: pointcloud_conditional
  - override /hardware: gpu
dataset:
  preprocess:
    num_condition_points: 2048
