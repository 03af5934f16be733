# @package _global_
# smoke=tiny: every stage at tiny sizes, in seconds on 2 cores, on top of whatever else is chosen (an experiment, a
# dataset): the smoke run (python -m fourd.pipeline.quickstart experiment=smoke) and the test suite use it.
# The SDF stage of the quickstart at tiny sizes, and one stage of the smoke run (conf/experiment/smoke.yaml):
#   python train.py experiment=quickstart_sdf smoke=tiny
#   python train.py experiment=smoke model=deformation
# This file only switches it on; its settings come after the experiment's, so that they win (conf/train.yaml):
#   conf/smoke/common/tiny_common.yaml    data sizes and batches every stage shares
#   conf/smoke/model/tiny_<model>.yaml    each model's network sizes, epochs and validation pictures
#   conf/smoke/motion/tiny_<motion>.yaml  each motion code's sizes (model=deformation)
# Command-line overrides still win over all of them (smoke=tiny trainer.max_epochs=1).
