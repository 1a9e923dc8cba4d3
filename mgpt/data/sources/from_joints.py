"""Turn raw joint positions into a MotionRecord: resample to the skeleton's rate, compute features."""

from __future__ import annotations

import numpy as np

from mgpt.data.records import Caption, MotionRecord
from mgpt.data.sources.common import ItemRejected, check_finite, check_length, resample_linear
from mgpt.motion import features_to_joints, joints_to_features
from mgpt.motion.errors import MotionShapeError, MotionValueError
from mgpt.motion.skeleton import get_skeleton


def record_from_joints(
    motion_id: str,
    source: str,
    joints: np.ndarray,
    src_fps: float,
    skeleton: str,
    captions: list[Caption],
    keep_joints: bool = False,
    min_frames: int | None = None,
    max_frames: int | None = None,
    split: str | None = None,
    meta: dict | None = None,
) -> MotionRecord:
    """joints: (T, J, 3), Y-up, in the skeleton's units (m for humanml3d, mm for kit).

    The length limits apply to the feature frames (one fewer than the resampled joint frames).
    With keep_joints, record.joints are the joints recovered from the features (the canonical
    skeleton, same frame count), as HumanML3D's new_joints are.
    """
    skel = get_skeleton(skeleton)
    check_finite(joints, motion_id)
    joints = resample_linear(np.asarray(joints, dtype=np.float64), src_fps, skel.fps)
    if joints.shape[0] < 2:
        raise ItemRejected("too_short", f"{motion_id}: {joints.shape[0]} frame(s) at {skel.fps} fps, features need 2")
    check_length(joints.shape[0] - 1, min_frames, max_frames, motion_id)
    try:
        features = np.asarray(joints_to_features(joints.astype(np.float32), skeleton=skel.name), dtype=np.float32)
    except MotionShapeError as err:
        raise ItemRejected("bad_shape", f"{motion_id}: {err}") from None
    except MotionValueError as err:
        raise ItemRejected("non_finite", f"{motion_id}: {err}") from None
    check_finite(features, f"{motion_id} features")
    recovered = None
    if keep_joints:
        recovered = np.asarray(features_to_joints(features, skeleton=skel.name), dtype=np.float32)
    return MotionRecord(
        id=motion_id,
        source=source,
        fps=skel.fps,
        skeleton=skel.name,
        features=features,
        joints=recovered,
        captions=list(captions),
        split=split,
        meta=dict(meta or {}, source_fps=float(src_fps)),
    )
