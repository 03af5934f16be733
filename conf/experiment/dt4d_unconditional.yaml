# @package _global_
# Unconditional 4D generation on DeformingThings4D animals (paper Sec. 4.2, Table 1): 1,772 animal sequences,
# 16 frames sampled evenly, 4,096 vertices, seeded 80/5/15 split; the paper's network sizes and optimisation
# are the defaults of conf/model/*.yaml (SDF and deformation: Adam, batch 4, lr 1e-4 halved every 125 epochs,
# 2,000 epochs, K = 40 parts; diffusion: Adam, batch 16, lr 1e-5, 4,000 epochs). Three runs:
#   python train.py experiment=dt4d_unconditional model=sdf dataset.data_dir=/data/DeformingThings4D
#   python train.py experiment=dt4d_unconditional model=deformation dataset.data_dir=/data/DeformingThings4D
#   python train.py experiment=dt4d_unconditional model=diffusion dataset.data_dir=/data/DeformingThings4D \
#       model.stage1.sdf=<sdf run> model.stage1.deformation=<deformation run>
defaults:
  - override /dataset: deformingthings4d
  - override /task: unconditional
  - override /hardware: gpu
