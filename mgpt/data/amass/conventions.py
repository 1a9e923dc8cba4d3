"""The HumanML3D build conventions applied to 20 fps Y-up joints: head trims, cut, x flip, mirror.

Numbers are those of docs/datasets.md ("Rebuilding HumanML3D from AMASS"). The mirror functions use
`mgpt.motion.mirror` (the project's one definition of left/right), re-exported here so the build
code has one import site.
"""

from __future__ import annotations

import numpy as np

from mgpt.motion.mirror import mirror_caption, mirror_joints

# Seconds dropped from the start of every sequence of these sub-datasets before the index cut.
HEAD_TRIM_SECONDS: dict[str, float] = {
    "Eyes_Japan_Dataset": 3.0,
    "MPI_HDM05": 3.0,
    "TotalCapture": 1.0,
    "MPI_Limits": 1.0,
    "Transitions_mocap": 0.5,
}
HUMANACT12 = "humanact12"

__all__ = [
    "HEAD_TRIM_SECONDS",
    "HUMANACT12",
    "cut_frames",
    "humanml3d_clip",
    "mirror_caption",
    "mirror_joints",
    "negate_x",
    "trim_head",
]


def trim_head(joints: np.ndarray, subdataset: str, fps: float) -> np.ndarray:
    """Drop the sub-dataset's head seconds (none for sub-datasets not in HEAD_TRIM_SECONDS)."""
    return joints[int(HEAD_TRIM_SECONDS.get(subdataset, 0.0) * fps) :]


def cut_frames(joints: np.ndarray, start: int, end: int) -> np.ndarray:
    """Frames [start:end]; end == -1 means to the last frame inclusive."""
    return joints[start:] if end == -1 else joints[start:end]


def negate_x(joints: np.ndarray) -> np.ndarray:
    out = np.array(joints, copy=True)
    out[..., 0] *= -1
    return out


def humanml3d_clip(joints: np.ndarray, subdataset: str, start: int, end: int, fps: float) -> np.ndarray:
    """Joints of one index.csv row: head trim, cut, then x negation (HumanAct12: cut only)."""
    if subdataset == HUMANACT12:
        return cut_frames(joints, start, end)
    return negate_x(cut_frames(trim_head(joints, subdataset, fps), start, end))
