"""Motion representation: skeletons, rotations, joints <-> features, normalisation, mirroring.

Pure numpy/torch; importing this package does not import torch (torch inputs are detected by type).
"""

from mgpt.motion.errors import MotionError, MotionShapeError, MotionValueError, UnknownSkeletonError
from mgpt.motion.features import (
    features_to_joints,
    features_to_joints_torch,
    joints_to_features,
    ric_positions,
)
from mgpt.motion.mirror import mirror_caption, mirror_features, mirror_joints, mirror_tokens
from mgpt.motion.normalizer import Normalizer
from mgpt.motion.retarget import canonicalize_joints
from mgpt.motion.skeleton import Skeleton, get_skeleton

__all__ = [
    "MotionError",
    "MotionShapeError",
    "MotionValueError",
    "Normalizer",
    "Skeleton",
    "UnknownSkeletonError",
    "canonicalize_joints",
    "features_to_joints",
    "features_to_joints_torch",
    "get_skeleton",
    "joints_to_features",
    "mirror_caption",
    "mirror_features",
    "mirror_joints",
    "mirror_tokens",
    "ric_positions",
]
