"""Motion arrays in and out of the bundle and the command line (numpy only, no torch).

A motion is either a feature sequence (T, D) or joint positions (T, J, 3); which one, and which
skeleton (HumanML3D: D = 263, J = 22; KIT-ML: D = 251, J = 21), is read off the shape. Outputs are
written by file suffix: .gif / .mp4 (animation), .png (film strip), .bvh, .joints.npy (joints),
.npy (features).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mgpt.bundle.errors import MotionInputError, RequestError
from mgpt.motion import features_to_joints, joints_to_features
from mgpt.motion.skeleton import get_skeleton, skeleton_names

# Longest suffix first: ".joints.npy" must win over ".npy".
OUTPUT_KINDS = {".joints.npy": "joints", ".npy": "features", ".bvh": "bvh", ".gif": "gif", ".mp4": "mp4", ".png": "png"}


@dataclass
class MotionInput:
    """A checked motion: float32 array, what it holds, and the skeleton it belongs to."""

    array: np.ndarray
    kind: str  # "features" | "joints"
    skeleton: str  # "humanml3d" | "kit"
    source: str = "array"

    @property
    def num_frames(self) -> int:
        return int(self.array.shape[0])


def accepted_shapes() -> str:
    parts = []
    for name in skeleton_names():
        skel = get_skeleton(name)
        parts.append(f"{name}: features (T, {skel.feature_dim}) or joints (T, {skel.num_joints}, 3)")
    return "; ".join(parts)


def _as_array(motion: Any) -> np.ndarray:
    if type(motion).__module__.startswith("torch"):
        motion = motion.detach().cpu().numpy()
    return np.asarray(motion)


def identify_motion(motion: Any, skeleton: str | None = None, source: str = "array") -> MotionInput:
    """Check a motion array and tell features from joints and HumanML3D from KIT by its shape.

    `skeleton` states the layout instead of guessing it; a shape that does not fit it is an error.
    """
    arr = _as_array(motion)
    names = [skeleton] if skeleton is not None else list(skeleton_names())
    if skeleton is not None and skeleton not in skeleton_names():
        raise MotionInputError(f"unknown skeleton {skeleton!r}; choose one of {', '.join(skeleton_names())}")
    found = None
    for name in names:
        skel = get_skeleton(name)
        if arr.ndim == 2 and arr.shape[1] == skel.feature_dim:
            found = ("features", name)
        elif arr.ndim == 3 and arr.shape[1:] == (skel.num_joints, 3):
            found = ("joints", name)
        if found:
            break
    if found is None:
        stated = f" for skeleton {skeleton!r}" if skeleton else ""
        raise MotionInputError(
            f"{source}: an array of shape {arr.shape} is not a motion{stated}; expected {accepted_shapes()}"
        )
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise MotionInputError(f"{source}: motion values must be real numbers, got dtype {arr.dtype}")
    if arr.shape[0] == 0:
        raise MotionInputError(f"{source}: the motion has no frames")
    bad = ~np.isfinite(arr)
    if bad.any():
        frame = int(np.argwhere(bad)[0][0])
        raise MotionInputError(f"{source}: the motion contains NaN or Inf (first in frame {frame})")
    return MotionInput(arr.astype(np.float32), found[0], found[1], source)


def load_motion(path: str | Path, skeleton: str | None = None) -> MotionInput:
    """Read a `.npy` motion file (no pickles) and identify it."""
    path = Path(path)
    if not path.exists():
        raise MotionInputError(f"motion file {path} does not exist")
    if not path.is_file():
        raise MotionInputError(f"{path} is not a file")
    if path.suffix.lower() != ".npy":
        raise MotionInputError(f"{path}: motion files are .npy arrays (features or joints)")
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
        if "pickle" in str(err):  # numpy's message would suggest loading it unsafely
            raise MotionInputError(
                f"cannot read {path}: not a plain numeric .npy array (either not a .npy file at "
                "all or one holding pickled objects, which are never loaded)"
            ) from None
        raise MotionInputError(f"cannot read {path} as a numpy array: {err}") from None
    return identify_motion(arr, skeleton, str(path))


# ---- outputs ----------------------------------------------------------------------------------


def output_kind(path: str | Path) -> str:
    """What a file name asks for: gif | mp4 | png | bvh | joints | features."""
    name = Path(path).name.lower()
    for suffix, kind in OUTPUT_KINDS.items():
        if name.endswith(suffix) and len(name) > len(suffix):
            return kind
    raise RequestError(
        f"cannot write {Path(path).name!r}: the output name must end in one of {', '.join(OUTPUT_KINDS)}"
    )


def check_output(path: str | Path) -> str:
    """Fail before any work is done: known suffix, existing folder, ffmpeg for .mp4."""
    kind = output_kind(path)
    parent = Path(path).parent
    if not parent.is_dir():
        raise RequestError(f"output folder {parent} does not exist")
    if kind == "mp4" and shutil.which("ffmpeg") is None:
        raise RequestError(
            "MP4 output needs the ffmpeg program on PATH, which was not found; install ffmpeg or write a .gif"
        )
    return kind


def numbered(path: str | Path, index: int) -> Path:
    """wave.gif -> wave_0.gif, wave.joints.npy -> wave_0.joints.npy."""
    path = Path(path)
    name = path.name
    suffix = next(s for s in OUTPUT_KINDS if name.lower().endswith(s))
    return path.with_name(f"{name[: -len(suffix)]}_{index}{name[-len(suffix) :]}")


def write_motion(
    path: str | Path,
    skeleton: str,
    fps: float | None = None,
    features: np.ndarray | None = None,
    joints: np.ndarray | None = None,
    caption: str | None = None,
    given: np.ndarray | None = None,
) -> Path:
    """Write one motion in the format the suffix names. Joints are recovered from features when
    only features are given; features are computed from joints (one frame fewer) when a .npy
    is asked for and only joints are given. `given` marks frames given rather than generated."""
    path = Path(path)
    kind = check_output(path)
    if features is None and joints is None:
        raise RequestError(f"nothing to write to {path}: the answer holds no motion")
    fps = float(fps if fps is not None else get_skeleton(skeleton).fps)
    if kind == "features":
        from mgpt.export import save_features  # scipy only for exports

        if features is None:
            features = joints_to_features(joints, skeleton=skeleton)
        return save_features(path, features, skeleton)
    if joints is None:
        joints = features_to_joints(features, skeleton=skeleton)
    joints = np.asarray(joints)
    if kind == "joints":
        from mgpt.export import save_joints  # scipy only for exports

        return save_joints(path, joints, skeleton)
    if kind == "bvh":
        from mgpt.export import BvhExportConfig, export_bvh  # scipy only for exports

        return export_bvh(path, joints, skeleton, BvhExportConfig(fps=fps)).path
    masks = None if given is None else [np.asarray(given, dtype=bool)]
    if kind == "png":
        from mgpt.render import render_filmstrip  # matplotlib/ffmpeg only for pictures

        return render_filmstrip(joints, path, captions=[caption], given_masks=masks, skeleton=skeleton)
    from mgpt.render import render_video  # matplotlib/ffmpeg only for pictures

    render_video(joints, path, captions=[caption], given_masks=masks, fps=fps, skeleton=skeleton)
    return path
