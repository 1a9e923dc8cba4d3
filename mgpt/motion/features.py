"""Joint positions <-> the HumanML3D-style redundant motion features (263-d / 251-d).

Layout and processing follow docs/motion-format.md. `joints_to_features` is numpy
(torch input is converted and the result converted back; it is not differentiable).
`features_to_joints` is vectorised over any leading batch dims; `features_to_joints_torch` is its
differentiable torch twin for training losses.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mgpt.motion.errors import MotionShapeError, MotionValueError
from mgpt.motion.quaternion import qfix, qinv, qmul, qrot, quat_to_cont6d
from mgpt.motion.retarget import canonicalize_joints, check_joints, inverse_kinematics
from mgpt.motion.skeleton import Skeleton, get_skeleton

SkeletonLike = str | Skeleton


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def _out_dtype(x: np.ndarray) -> np.dtype:
    return x.dtype if np.issubdtype(x.dtype, np.floating) else np.dtype(np.float32)


def foot_contacts(positions: np.ndarray, skel: Skeleton, threshold: float | None = None) -> np.ndarray:
    """(T, J, 3) -> (T-1, 4) contacts (left ankle, left toe, right ankle, right toe) as 0/1.

    A foot joint touches when its squared displacement t -> t+1 (x, y, z summed) is below
    `threshold` (default: the skeleton's `foot_contact_threshold`, in its units squared).
    """
    thr = skel.foot_contact_threshold if threshold is None else float(threshold)
    feet = list(skel.foot_left) + list(skel.foot_right)
    step = positions[1:, feet] - positions[:-1, feet]
    return ((step**2).sum(-1) < thr).astype(np.float64)


def joints_to_features(joints: Any, skeleton: SkeletonLike = "humanml3d", foot_threshold: float | None = None) -> Any:
    """(T, J, 3) joint positions (Y up, skeleton units) -> (T-1, D) features.

    Steps: retarget to the target bone lengths, floor, XZ origin and +Z facing at frame 0
    (`canonicalize_joints`), foot contacts, inverse kinematics with the smoothed root rotation,
    then root velocities, ric positions, 6-D rotations and joint velocities.
    """
    skel = get_skeleton(skeleton)
    if _is_torch(joints):
        import torch  # only for tensor input: mgpt.motion imports without torch

        out = joints_to_features(joints.detach().cpu().numpy(), skel, foot_threshold)
        return torch.from_numpy(out).to(device=joints.device)
    arr = np.asarray(joints)
    pos = canonicalize_joints(check_joints(arr, skel, min_frames=2), skel)
    contacts = foot_contacts(pos, skel, foot_threshold)

    quats = qfix(inverse_kinematics(pos, skel, smooth_forward=True))
    root_rot = quats[:, 0]  # (T, 4), pure rotations about Y
    root_step = qmul(root_rot[1:], qinv(root_rot[:-1]))
    angular_velocity = np.arcsin(np.clip(root_step[:, 2:3], -1.0, 1.0))
    linear_velocity = qrot(root_rot[1:], pos[1:, 0] - pos[:-1, 0])[:, [0, 2]]
    root_height = pos[:-1, 0, 1:2]

    ric = pos.copy()
    ric[..., 0] -= pos[:, :1, 0]
    ric[..., 2] -= pos[:, :1, 2]
    ric = qrot(root_rot[:, None, :], ric)[:-1, 1:].reshape(len(pos) - 1, -1)
    rotations = quat_to_cont6d(quats[:-1, 1:]).reshape(len(pos) - 1, -1)
    velocities = qrot(root_rot[:-1, None, :], pos[1:] - pos[:-1]).reshape(len(pos) - 1, -1)

    feats = np.concatenate(
        [angular_velocity, linear_velocity, root_height, ric, rotations, velocities, contacts], axis=-1
    )
    return feats.astype(_out_dtype(arr), copy=False)


def _check_features(shape: tuple[int, ...], skel: Skeleton) -> None:
    if len(shape) < 2 or shape[-1] != skel.feature_dim:
        raise MotionShapeError(
            f"expected features of shape (..., T, {skel.feature_dim}) for skeleton {skel.name!r}, got {tuple(shape)}"
        )
    if shape[-2] < 1:
        raise MotionShapeError("features have no frames")


def ric_positions(features: Any, skeleton: SkeletonLike = "humanml3d") -> Any:
    """(..., T, D) -> (..., T, J-1, 3) root-relative, facing-normalised positions of joints 1..J-1
    (a view of the ric slice, numpy or torch)."""
    skel = get_skeleton(skeleton)
    _check_features(tuple(features.shape), skel)
    ric = features[..., skel.feature_slices()["ric"]]
    return ric.reshape(*ric.shape[:-1], skel.num_joints - 1, 3)


def root_rotation_and_position(features: Any) -> tuple[Any, Any]:
    """(..., T, D) -> root quaternions (..., T, 4) and root positions (..., T, 3) (numpy or torch).

    The rotation angle about Y is the cumulative sum of the previous frames' stored angular
    velocities (a half angle, so q = (cos a, 0, sin a, 0)); the root X/Z is the cumulative sum of
    the previous frames' velocities, each rotated by the inverse of its frame's root rotation.
    """
    if _is_torch(features):
        import torch  # only for tensor input: mgpt.motion imports without torch

        f = features
        angle = torch.cumsum(torch.cat([torch.zeros_like(f[..., :1, 0]), f[..., :-1, 0]], -1), -1)
        zero = torch.zeros_like(angle)
        quat = torch.stack([torch.cos(angle), zero, torch.sin(angle), zero], -1)
        step_xz = torch.cat([torch.zeros_like(f[..., :1, 1:3]), f[..., :-1, 1:3]], -2)
        step = torch.stack([step_xz[..., 0], torch.zeros_like(angle), step_xz[..., 1]], -1)
        root = torch.cumsum(qrot(qinv(quat), step), -2)
        root = torch.cat([root[..., :1], f[..., 3:4], root[..., 2:3]], -1)
        return quat, root
    f = np.asarray(features, dtype=np.float64)
    angle = np.cumsum(np.concatenate([np.zeros_like(f[..., :1, 0]), f[..., :-1, 0]], -1), -1)
    zero = np.zeros_like(angle)
    quat = np.stack([np.cos(angle), zero, np.sin(angle), zero], -1)
    step = np.zeros(f.shape[:-1] + (3,))
    step[..., 1:, 0] = f[..., :-1, 1]
    step[..., 1:, 2] = f[..., :-1, 2]
    root = np.cumsum(qrot(qinv(quat), step), -2)
    root[..., 1] = f[..., 3]
    return quat, root


def features_to_joints_torch(features: Any, skeleton: SkeletonLike = "humanml3d") -> Any:
    """Differentiable (..., T, D) torch features -> (..., T, J, 3) torch joint positions."""
    import torch  # only for tensor input: mgpt.motion imports without torch

    skel = get_skeleton(skeleton)
    if not isinstance(features, torch.Tensor):
        raise MotionValueError(f"features_to_joints_torch needs a torch.Tensor, got {type(features).__name__}")
    _check_features(tuple(features.shape), skel)
    quat, root = root_rotation_and_position(features)
    local = ric_positions(features, skel)
    inv = qinv(quat)[..., None, :]
    world = qrot(inv, local)
    offset_xz = torch.stack([root[..., 0], torch.zeros_like(root[..., 0]), root[..., 2]], -1)
    world = world + offset_xz[..., None, :]
    return torch.cat([root[..., None, :], world], -2)


def features_to_joints(features: Any, skeleton: SkeletonLike = "humanml3d") -> Any:
    """(..., T, D) features -> (..., T, J, 3) joint positions (same frame count).

    numpy in, numpy out (float64 inside, returned in the input's float dtype); torch in, torch out
    (differentiable, see `features_to_joints_torch`).
    """
    if _is_torch(features):
        return features_to_joints_torch(features, skeleton)
    skel = get_skeleton(skeleton)
    arr = np.asarray(features)
    _check_features(arr.shape, skel)
    if not np.isfinite(arr).all():
        raise MotionValueError("features contain NaN or Inf")
    quat, root = root_rotation_and_position(arr)
    world = qrot(qinv(quat)[..., None, :], ric_positions(arr.astype(np.float64), skel))
    world[..., 0] += root[..., None, 0]
    world[..., 2] += root[..., None, 2]
    joints = np.concatenate([root[..., None, :], world], axis=-2)
    return joints.astype(_out_dtype(arr), copy=False)
