"""Skeleton definitions of the two benchmark datasets (HumanML3D / SMPL-22 and KIT-ML / MMM-21).

A `Skeleton` carries everything the feature code needs: joint order, kinematic chains, the raw
(unit) bone directions used as rest directions by the inverse kinematics, the target bone lengths
every clip is retargeted to, the facing and foot joints, and the left/right mirror pairs.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from mgpt.motion.errors import MotionShapeError, UnknownSkeletonError


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A tree skeleton with Y up. Arrays are float64 numpy; treat them as read-only."""

    name: str
    joint_names: tuple[str, ...]
    kinematic_chains: tuple[tuple[int, ...], ...]
    raw_offsets: np.ndarray  # (J, 3) unit rest direction of each bone, child relative to parent
    bone_lengths: np.ndarray  # (J,) length of the bone ending at each joint (0 for the root)
    fps: float
    # (right_hip, left_hip, right_shoulder, left_shoulder) in the dataset code's argument order.
    face_joints: tuple[int, int, int, int]
    foot_left: tuple[int, int]  # (ankle, toe/foot): first two foot-contact dims
    foot_right: tuple[int, int]  # last two foot-contact dims
    left_joints: tuple[int, ...]  # mirror pairs: left_joints[i] <-> right_joints[i]
    right_joints: tuple[int, ...]
    leg_joints: tuple[int, int]  # bones summed into the "leg length" used to scale the root path
    # Squared per-frame displacement (summed over x, y, z, in `units`) below which a foot touches.
    foot_contact_threshold: float
    units: str  # a key of METRES_PER_UNIT: "m" or "mm"
    # Frames: the dataset's loaders keep min_frames..max_kept_frames (the shard builders' limits); models
    # are trained on and asked for at most max_frames, the benchmark protocol's crop of longer motions.
    min_frames: int
    max_kept_frames: int = 199
    max_frames: int = 196
    parents: list[int] = field(init=False)  # -1 for the root
    target_offsets: np.ndarray = field(init=False)  # (J, 3) raw direction * target bone length

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        raw = np.asarray(self.raw_offsets, dtype=np.float64)
        lengths = np.asarray(self.bone_lengths, dtype=np.float64)
        if raw.shape != (n, 3) or lengths.shape != (n,):
            raise MotionShapeError(
                f"skeleton {self.name!r}: raw_offsets {raw.shape} / bone_lengths {lengths.shape} do not fit {n} joints"
            )
        parents = [-2] * n
        parents[0] = -1
        for chain in self.kinematic_chains:
            for parent, child in zip(chain[:-1], chain[1:]):
                parents[child] = parent
        if -2 in parents:
            raise MotionShapeError(
                f"skeleton {self.name!r}: joints {[i for i, p in enumerate(parents) if p == -2]} "
                "are in no kinematic chain"
            )
        if len(self.left_joints) != len(self.right_joints):
            raise MotionShapeError(f"skeleton {self.name!r}: left/right joint lists differ in size")
        raw.setflags(write=False)
        lengths.setflags(write=False)
        target = raw * lengths[:, None]
        target.setflags(write=False)
        object.__setattr__(self, "raw_offsets", raw)
        object.__setattr__(self, "bone_lengths", lengths)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "target_offsets", target)

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def feature_dim(self) -> int:
        """4 root dims + ric (J-1)*3 + 6-D rotations (J-1)*6 + velocities J*3 + 4 contacts."""
        j = self.num_joints
        return 4 + (j - 1) * 9 + j * 3 + 4

    @property
    def mirror_permutation(self) -> np.ndarray:
        """perm[j] = the joint that j becomes after a left/right mirror."""
        perm = np.arange(self.num_joints)
        perm[list(self.left_joints)] = self.right_joints
        perm[list(self.right_joints)] = self.left_joints
        return perm

    def feature_slices(self) -> dict[str, slice]:
        """Where each part of the feature vector lives (see docs/motion-format.md, "The per-frame feature vector")."""
        j = self.num_joints
        ric_end = 4 + (j - 1) * 3
        rot_end = ric_end + (j - 1) * 6
        vel_end = rot_end + j * 3
        return {
            "root_angular_velocity": slice(0, 1),
            "root_linear_velocity": slice(1, 3),
            "root_height": slice(3, 4),
            "ric": slice(4, ric_end),
            "rotations": slice(ric_end, rot_end),
            "velocities": slice(rot_end, vel_end),
            "foot_contacts": slice(vel_end, vel_end + 4),
        }

    def bone_lengths_of(self, joints: np.ndarray) -> np.ndarray:
        """(..., J, 3) joint positions -> (..., J) bone lengths (0 for the root)."""
        joints = np.asarray(joints, dtype=np.float64)
        if joints.shape[-2:] != (self.num_joints, 3):
            raise MotionShapeError(f"expected (..., {self.num_joints}, 3) joints for {self.name!r}, got {joints.shape}")
        parents = np.array(self.parents)
        parents[0] = 0
        return np.linalg.norm(joints - joints[..., parents, :], axis=-1)

    def with_target_from(self, joints: np.ndarray) -> Skeleton:
        """A copy whose target bone lengths are measured on a reference pose or clip.

        `joints` is (J, 3) or (T, J, 3); a clip is measured on its first frame, as the dataset
        processing does with its reference clip.
        """
        joints = np.asarray(joints, dtype=np.float64)
        if joints.ndim == 3:
            joints = joints[0]
        lengths = self.bone_lengths_of(joints)
        return dataclasses.replace(self, bone_lengths=lengths)


_SMPL22_NAMES = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
)

_SMPL22_RAW = (
    (0, 0, 0),
    (1, 0, 0),
    (-1, 0, 0),
    (0, 1, 0),
    (0, -1, 0),
    (0, -1, 0),
    (0, 1, 0),
    (0, -1, 0),
    (0, -1, 0),
    (0, 1, 0),
    (0, 0, 1),
    (0, 0, 1),
    (0, 1, 0),
    (1, 0, 0),
    (-1, 0, 0),
    (0, 0, 1),
    (0, -1, 0),
    (0, -1, 0),
    (0, -1, 0),
    (0, -1, 0),
    (0, -1, 0),
    (0, -1, 0),
)

# Bone lengths (metres) of the HumanML3D target skeleton, measured on frame 0 of
# HumanML3D new_joints/000000.npy (constant over its frames to 1.4e-7; clip 012314 agrees to
# 1.2e-6). Embedded so the package works without the dataset. Index = child joint.
_SMPL22_LENGTHS = (
    0.0,
    0.1030739932,
    0.1098833822,
    0.1315682067,
    0.3936231977,
    0.3901882303,
    0.1431902182,
    0.4324329924,
    0.4256434109,
    0.0573647736,
    0.1433818261,
    0.1494190842,
    0.2193600498,
    0.1374868276,
    0.1433827856,
    0.1030392389,
    0.1316140231,
    0.1229843641,
    0.2568399286,
    0.2630918673,
    0.2660117681,
    0.2698763691,
)

# KIT-ML (MMM) joints. Left/right labels follow docs/motion-format.md: facing joints (right hip, left hip,
# right shoulder, left shoulder) = 11, 16, 5, 8 and feet right 14,15 / left 19,20.
_KIT21_NAMES = (
    "root",
    "pelvis",
    "torso",
    "lower_neck",
    "head",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "right_hip",
    "right_knee",
    "right_ankle",
    "right_metatarsal",
    "right_toe",
    "left_hip",
    "left_knee",
    "left_ankle",
    "left_metatarsal",
    "left_toe",
)

_KIT21_RAW = (
    (0, 0, 0),
    (0, 1, 0),
    (0, 1, 0),
    (0, 1, 0),
    (0, 1, 0),
    (1, 0, 0),
    (0, -1, 0),
    (0, -1, 0),
    (-1, 0, 0),
    (0, -1, 0),
    (0, -1, 0),
    (1, 0, 0),
    (0, -1, 0),
    (0, -1, 0),
    (0, 0, 1),
    (0, 0, 1),
    (-1, 0, 0),
    (0, -1, 0),
    (0, -1, 0),
    (0, 0, 1),
    (0, 0, 1),
)

# APPROXIMATE KIT bone lengths in millimetres (an adult of ~1.75 m; no KIT joint file is
# available here to measure them). Real KIT processing takes them from a reference clip: use
# `get_skeleton("kit").with_target_from(reference_joints)` to match the dataset exactly.
_KIT21_LENGTHS = (
    0.0,
    100.0,
    250.0,
    250.0,
    150.0,
    180.0,
    290.0,
    250.0,
    180.0,
    290.0,
    250.0,
    100.0,
    420.0,
    420.0,
    130.0,
    60.0,
    100.0,
    420.0,
    420.0,
    130.0,
    60.0,
)

# The contact threshold is a squared per-frame displacement, so it depends on units and fps.
# HumanML3D: 0.002 m^2 at 20 fps (~0.89 m/s). KIT: the same speed in mm at 12.5 fps:
# 0.002 * 1000^2 * (20 / 12.5)^2 = 5120 mm^2.
_HUMANML3D_CONTACT = 0.002
_KIT_CONTACT = 0.002 * 1000.0**2 * (20.0 / 12.5) ** 2


def _humanml3d() -> Skeleton:
    return Skeleton(
        name="humanml3d",
        joint_names=_SMPL22_NAMES,
        kinematic_chains=(
            (0, 2, 5, 8, 11),
            (0, 1, 4, 7, 10),
            (0, 3, 6, 9, 12, 15),
            (9, 14, 17, 19, 21),
            (9, 13, 16, 18, 20),
        ),
        raw_offsets=np.array(_SMPL22_RAW, dtype=np.float64),
        bone_lengths=np.array(_SMPL22_LENGTHS, dtype=np.float64),
        fps=20.0,
        face_joints=(2, 1, 17, 16),
        foot_left=(7, 10),
        foot_right=(8, 11),
        left_joints=(1, 4, 7, 10, 13, 16, 18, 20),
        right_joints=(2, 5, 8, 11, 14, 17, 19, 21),
        leg_joints=(5, 8),
        foot_contact_threshold=_HUMANML3D_CONTACT,
        units="m",
        min_frames=40,
    )


def _kit() -> Skeleton:
    return Skeleton(
        name="kit",
        joint_names=_KIT21_NAMES,
        kinematic_chains=(
            (0, 11, 12, 13, 14, 15),
            (0, 16, 17, 18, 19, 20),
            (0, 1, 2, 3, 4),
            (3, 5, 6, 7),
            (3, 8, 9, 10),
        ),
        raw_offsets=np.array(_KIT21_RAW, dtype=np.float64),
        bone_lengths=np.array(_KIT21_LENGTHS, dtype=np.float64),
        fps=12.5,
        face_joints=(11, 16, 5, 8),
        foot_left=(19, 20),
        foot_right=(14, 15),
        left_joints=(8, 9, 10, 16, 17, 18, 19, 20),
        right_joints=(5, 6, 7, 11, 12, 13, 14, 15),
        leg_joints=(17, 18),  # thigh + shin, as the KIT-ML processing measures the leg
        foot_contact_threshold=_KIT_CONTACT,
        units="mm",
        min_frames=24,
    )


_BUILDERS = {"humanml3d": _humanml3d, "kit": _kit}
_ALIASES = {
    "t2m": "humanml3d",
    "hml3d": "humanml3d",
    "smpl22": "humanml3d",
    "kitml": "kit",
    "kit-ml": "kit",
    "kit_ml": "kit",
}
_CACHE: dict[str, Skeleton] = {}
METRES_PER_UNIT = {"m": 1.0, "cm": 0.01, "mm": 0.001}


def skeleton_names() -> tuple[str, ...]:
    return tuple(_BUILDERS)


def get_skeleton(name: str | Skeleton) -> Skeleton:
    """The skeleton called `name` ("humanml3d" or "kit", a few aliases accepted); a Skeleton
    passes through unchanged so APIs can take either."""
    if isinstance(name, Skeleton):
        return name
    key = _ALIASES.get(str(name).lower(), str(name).lower())
    if key not in _BUILDERS:
        raise UnknownSkeletonError(
            f"unknown skeleton {name!r}; known: {', '.join(_BUILDERS)} (aliases: {', '.join(_ALIASES)})"
        )
    if key not in _CACHE:
        _CACHE[key] = _BUILDERS[key]()
    return _CACHE[key]


def skeleton_for_feature_dim(dim: int) -> Skeleton:
    """The benchmark skeleton whose feature vector has `dim` entries (263 -> humanml3d, 251 -> kit)."""
    for key in _BUILDERS:
        skel = get_skeleton(key)
        if skel.feature_dim == dim:
            return skel
    raise MotionShapeError(f"no known skeleton has feature dimension {dim}")


# The skeleton the defaults describe (the paper's HumanML3D setup): frame rate, features, lengths.
HUMANML3D = get_skeleton("humanml3d")
