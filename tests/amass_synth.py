"""Synthetic SMPL-H model files and AMASS sequences for the AMASS tests (no real data can ship).

The model has one vertex per joint (J_regressor one-hot onto them) plus a few extra vertices, a
human-like rest skeleton in SMPL's own frame (Y up, facing +Z, left = +x) and random shape
directions. Sequences are written as AMASS does: Z up, the body stood up by a root rotation of
+90 degrees about X, a walking-like leg swing and a forward translation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mgpt.data.amass.body_model import SMPLH_PARENTS

# Bone vectors (child - parent) of the 22 body joints in SMPL's rest frame, metres.
_BODY_BONES = {
    1: (0.09, -0.08, 0.0),
    2: (-0.09, -0.08, 0.0),
    3: (0.0, 0.11, -0.02),
    4: (0.02, -0.38, 0.0),
    5: (-0.02, -0.38, 0.0),
    6: (0.0, 0.13, 0.01),
    7: (0.0, -0.40, -0.03),
    8: (0.0, -0.40, -0.03),
    9: (0.0, 0.05, 0.02),
    10: (0.0, -0.06, 0.12),
    11: (0.0, -0.06, 0.12),
    12: (0.0, 0.21, -0.03),
    13: (0.08, 0.11, -0.01),
    14: (-0.08, 0.11, -0.01),
    15: (0.0, 0.09, 0.05),
    16: (0.11, 0.04, -0.01),
    17: (-0.11, 0.04, -0.01),
    18: (0.26, -0.01, -0.02),
    19: (-0.26, -0.01, -0.02),
    20: (0.25, 0.01, 0.0),
    21: (-0.25, 0.01, 0.0),
}
NUM_EXTRA_VERTICES = 6
LEFT_HIP, RIGHT_HIP, LEFT_KNEE, RIGHT_KNEE = 1, 2, 4, 5


def rest_joints(scale: float = 1.0) -> np.ndarray:
    """(52, 3) rest joints: the body above, hand joints 3 cm apart along each hand's outward x."""
    joints = np.zeros((52, 3))
    for child, parent in enumerate(SMPLH_PARENTS):
        if parent < 0:
            continue
        if child in _BODY_BONES:
            bone = np.array(_BODY_BONES[child])
        else:
            side = 1.0 if child < 37 else -1.0
            finger = ((child - 22) % 15) // 3
            bone = np.array([0.03 * side, 0.0, 0.015 * (finger - 2) if parent in (20, 21) else 0.0])
        joints[child] = joints[parent] + bone * scale
    return joints


def model_arrays(scale: float = 1.0, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    joints = rest_joints(scale)
    vertices = np.concatenate([joints, rng.normal(0, 0.1, (NUM_EXTRA_VERTICES, 3))])
    regressor = np.zeros((52, len(vertices)))
    regressor[np.arange(52), np.arange(52)] = 1.0
    parents = np.array(SMPLH_PARENTS, dtype=np.int64)
    parents[0] = 4294967295  # as the real files store the root's parent (uint32 -1)
    return {
        "v_template": vertices,
        "shapedirs": rng.normal(0, 0.01, (len(vertices), 3, 16)),
        "J_regressor": regressor,
        "kintree_table": np.stack([parents, np.arange(52)]).astype(np.int64),
        "f": np.array([[0, 1, 2]], dtype=np.int32),
    }


GENDER_SCALES = {"male": 1.0, "female": 0.92, "neutral": 0.96}


def write_body_models(root: Path, genders=("male", "female", "neutral")) -> Path:
    """<root>/smplh/<gender>/model.npz for each gender (sizes differ so genders are told apart)."""
    for gender in genders:
        folder = root / "smplh" / gender
        folder.mkdir(parents=True, exist_ok=True)
        np.savez(folder / "model.npz", **model_arrays(GENDER_SCALES[gender], seed=len(gender)))
    return root


def stand_up_root(frames: int, spin_about_z: float = 0.0) -> np.ndarray:
    """(frames, 3) root axis-angles: +90 deg about X (Y-up body into Z-up world), then a turn about world Z."""
    rot = Rotation.from_euler("z", spin_about_z) * Rotation.from_euler("x", np.pi / 2)
    return np.repeat(rot.as_rotvec()[None], frames, axis=0)


def walking_poses(frames: int, fps: float, spin_about_z: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(poses (T,156), trans (T,3)): legs swinging, walking 1 m/s along world -Y.

    The swing speeds up and widens over time, so no two stretches of a sequence look alike (a
    periodic gait would hide an off-by-N-frames cut).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    poses = np.zeros((frames, 156))
    poses[:, 0:3] = stand_up_root(frames, spin_about_z)
    phase = 2 * np.pi * (0.8 * t + 0.05 * t**2)
    swing = (0.25 + 0.03 * t) * np.sin(phase)
    poses[:, 3 * LEFT_HIP] = swing
    poses[:, 3 * RIGHT_HIP] = -swing
    poses[:, 3 * LEFT_KNEE] = 0.3 * (1 + np.sin(phase + 1.0))
    poses[:, 3 * RIGHT_KNEE] = 0.3 * (1 - np.sin(phase + 1.0))
    poses[:, 66:] = rng.normal(0, 0.1, (frames, 90))  # hands move; body joints must not care
    trans = np.stack([np.zeros_like(t), -1.0 * t, np.full_like(t, 0.95)], axis=1)
    return poses, trans


def write_sequence(
    path: Path,
    frames: int = 240,
    fps: float = 120.0,
    gender: str = "male",
    spin_about_z: float = 0.0,
    betas: np.ndarray | None = None,
    seed: int = 0,
) -> Path:
    """An AMASS-style `.npz` sequence file."""
    poses, trans = walking_poses(frames, fps, spin_about_z, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        path,
        poses=poses,
        trans=trans,
        betas=np.zeros(16) if betas is None else betas,
        gender=np.array(gender),
        mocap_framerate=np.array(fps),
        dmpls=np.zeros((frames, 8)),
    )
    return path


def write_shape_only(path: Path) -> Path:
    """An AMASS shape file (betas and gender only, no poses), as some sub-datasets ship."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, betas=np.zeros(16), gender=np.array("female"))
    return path
