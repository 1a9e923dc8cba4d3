"""Synthetic clips for the motion tests: forward kinematics of smooth random joint rotations."""

from __future__ import annotations

import numpy as np

from mgpt.motion.quaternion import qmul, quat_about_y, quat_from_axis_angle
from mgpt.motion.retarget import forward_kinematics
from mgpt.motion.skeleton import Skeleton


def synthetic_clip(skel: Skeleton, frames: int = 60, seed: int = 0, bone_scale: float = 1.0) -> np.ndarray:
    """(frames, J, 3) walking-and-turning clip built by FK on `skel` with bones scaled by
    `bone_scale` (so retargeting has work to do). Units are the skeleton's."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, frames)[:, None]
    j = skel.num_joints
    axes = rng.normal(size=(j, 3))
    amplitude = rng.uniform(0.1, 0.6, size=j)
    phase = rng.uniform(0, 2 * np.pi, size=j)
    angles = amplitude * np.sin(2 * np.pi * 1.5 * t + phase)  # (T, J)
    local = quat_from_axis_angle(np.broadcast_to(axes, (frames, j, 3)), angles)
    heading = quat_about_y(rng.uniform(-np.pi, np.pi) + 2.0 * t[:, 0])
    # The root keeps a small tilt of its random rotation on top of the turning heading.
    tilt = local[:, 0] * np.array([1.0, 0.2, 0.2, 0.2])
    local[:, 0] = qmul(heading, tilt / np.linalg.norm(tilt, axis=-1, keepdims=True))
    height = skel.bone_lengths.max() * 2.5
    root = np.stack([np.sin(3 * t[:, 0]), np.full(frames, 1.0), 2.0 * t[:, 0]], -1) * height
    return forward_kinematics(local, root, skel.target_offsets * bone_scale, skel)
