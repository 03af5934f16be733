# @package _global_
# 4D completion on D-FAUST registrations (paper Table 2): 17-frame windows of 300 noisy tracked points.
# Train both stage-1 representations with the completion inputs:
#   python train.py experiment=dfaust_completion model=sdf dataset.data_dir=/data/D-FAUST
#   python train.py experiment=dfaust_completion model=deformation dataset.data_dir=/data/D-FAUST
# (dataset=synthetic_humans runs the same on the embedded synthetic humanoids.)
defaults:
  - override /dataset: dfaust
  - override /task: completion
