# @package model.net.motion
# The paper's learned motion code (Sec. 3.1): motion encoder g_m (per-frame tri-plane PointNet sampled at the part
# centres, then a GRU) and transformation decoder g_trans (MLP on concat(m_k, t)). fourd/nn/motion/learned.py.
# Its tri-plane encoder takes the settings of model.net (the skinning predictor's).
_target_: fourd.nn.motion.learned.LearnedMotion
_partial_: true            # completed by DeformationNet with its tri-plane encoder settings
latent_dim: 64             # D, motion feature per part
reads: planes              # what the GRU reads per part and frame: planes (the paper: the frame's tri-plane features at
                           # the rest centres) | poses (the part's Kabsch pose in that frame; fourd/nn/motion/learned.py)
pose_sweeps: 0             # reads=poses only: refitting passes of the poses (fourd/ops/parts.py refine_part_motion)
gru_layers: 1
center_input: true         # the GRU also reads the part centres (false: the paper's GRU; see docs/fidelity.md)
decoder_layers: 9
decoder_hidden: 512
