# @package model.net.motion
# The closed-form keyframe motion code: each part's weighted Kabsch motion at evenly spaced keyframes, as
# displacement + rotation vector (D = 6 * keyframes), interpolated linearly; only the rig learns.
# fourd/nn/motion/keyframes.py; see docs/options.md.
_target_: fourd.nn.motion.keyframes.KeyframeMotion
keyframes: 16
code_sweeps: 0             # passes that refit the parts' motions to their blend (0: each part's own Kabsch fit)
