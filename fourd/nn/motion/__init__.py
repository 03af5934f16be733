"""Motion codes of the deformation representation, chosen in the config (``model.net.motion``, conf/motion/):
the interface (`MotionCode`), the paper's learned code and the closed-form keyframe code."""

from fourd.nn.motion.base import MotionCode
from fourd.nn.motion.keyframes import KeyframeMotion, keyframe_weights, resample_frames
from fourd.nn.motion.learned import LearnedMotion

__all__ = ["MotionCode", "LearnedMotion", "KeyframeMotion", "keyframe_weights", "resample_frames"]
