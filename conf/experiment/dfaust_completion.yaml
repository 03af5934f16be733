# @package _global_
# 4D completion on D-FAUST registrations (paper Sec. 4.5, Table 2), with the data protocol of Occupancy Flow and CaDeX:
# 17-frame windows of 300 noisy tracked points (std 0.001), IoU on 100,000 uniform points per frame.
# fourd completes them with its own SDF + skinning pipeline, not the paper's CaDeX backbone (docs/fidelity.md).
# Optimisation: the paper's stage-1 settings from conf/model/*.yaml (Adam, batch 4, lr 1e-4 halved every
# 125 epochs, 2,000 epochs). Train both stage-1 representations with the completion inputs:
#   python train.py experiment=dfaust_completion model=sdf dataset.data_dir=/data/D-FAUST
#   python train.py experiment=dfaust_completion model=deformation dataset.data_dir=/data/D-FAUST
# With Occupancy Flow's split lists: add dataset.split.lists=/data/Humans/D-FAUST (train.lst/val.lst/test.lst).
# (dataset=synthetic_humans runs the same on the embedded synthetic humanoids: experiment=synthetic_completion.)
defaults:
  - override /dataset: dfaust
  - override /task: completion
  - override /hardware: gpu
dataset:
  preprocess:
    num_frames: 17
    frame_sampling: window
    num_input_points: 300
    input_noise_std: 0.001
    num_occupancy_points: 100000
