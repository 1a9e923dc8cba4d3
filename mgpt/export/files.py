"""Motion files for people and animation tools: features `.npy`, joints `.joints.npy`, `.bvh`.

`export_motion` writes one motion under a name into a folder, plus a `<name>.json` sidecar that
says what each file holds (skeleton, frame rate, frame count, units, caption, BVH fidelity).
Arrays are plain float32 `.npy` files (no pickles), readable with `np.load(allow_pickle=False)`.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mgpt.export.bvh_export import BvhExportConfig, export_bvh
from mgpt.export.errors import ExportError
from mgpt.motion.features import features_to_joints
from mgpt.motion.retarget import check_joints
from mgpt.motion.skeleton import Skeleton, get_skeleton

FORMATS = ("features", "joints", "bvh")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def _check_features(features: np.ndarray, skel: Skeleton) -> np.ndarray:
    arr = np.asarray(features)
    if arr.ndim != 2 or arr.shape[1] != skel.feature_dim:
        raise ExportError(f"expected features of shape (T, {skel.feature_dim}) for {skel.name!r}, got {arr.shape}")
    if arr.shape[0] < 1:
        raise ExportError("features have no frames")
    if not np.issubdtype(arr.dtype, np.floating) and not np.issubdtype(arr.dtype, np.integer):
        raise ExportError(f"features must be numeric, got dtype {arr.dtype}")
    if not np.isfinite(arr).all():
        raise ExportError("features contain NaN or Inf")
    return arr.astype(np.float32)


def save_features(path: str | Path, features: np.ndarray, skeleton: str | Skeleton = "humanml3d") -> Path:
    """Write (T, D) features (D = 263 for HumanML3D, 251 for KIT) as float32 `.npy`."""
    path = Path(path)
    if path.suffix != ".npy":
        raise ExportError(f"a features file name must end in .npy, got {path.name!r}")
    np.save(path, _check_features(features, get_skeleton(skeleton)), allow_pickle=False)
    return path


def save_joints(path: str | Path, joints: np.ndarray, skeleton: str | Skeleton = "humanml3d") -> Path:
    """Write (T, J, 3) joint positions in the skeleton's units as float32 `.joints.npy`."""
    path = Path(path)
    if not path.name.endswith(".joints.npy"):
        raise ExportError(f"a joints file name must end in .joints.npy, got {path.name!r}")
    np.save(path, check_joints(joints, get_skeleton(skeleton)).astype(np.float32), allow_pickle=False)
    return path


@dataclass
class ExportedMotion:
    """Paths written by `export_motion`, keyed by format, and the sidecar's content."""

    files: dict[str, Path]
    sidecar: Path
    info: dict = field(default_factory=dict)


def export_motion(
    out_dir: str | Path,
    name: str,
    *,
    features: np.ndarray | None = None,
    joints: np.ndarray | None = None,
    skeleton: str | Skeleton = "humanml3d",
    caption: str | None = None,
    formats: tuple[str, ...] = FORMATS,
    bvh_config: BvhExportConfig | None = None,
) -> ExportedMotion:
    """Write `<name>.npy` (features), `<name>.joints.npy`, `<name>.bvh` and `<name>.json`.

    Give features, joints or both; joints are recovered from features when only those are given
    (a features file needs features). The folder is created if needed.
    """
    skel = get_skeleton(skeleton)
    if not isinstance(name, str) or not _NAME.match(name):
        raise ExportError(f"export name {name!r} must be letters, digits, '.', '_' or '-' (no folders)")
    unknown = [f for f in formats if f not in FORMATS]
    if unknown or not formats:
        raise ExportError(f"unknown export formats {unknown or formats}; choose from {FORMATS}")
    if features is None and joints is None:
        raise ExportError("export_motion needs features, joints or both")
    if "features" in formats and features is None:
        raise ExportError("the 'features' format needs features; pass features= or drop the format")
    if joints is None:
        joints = features_to_joints(_check_features(features, skel), skel)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    info: dict = {
        "name": name,
        "skeleton": skel.name,
        "fps": skel.fps,
        "joint_units": skel.units,
        "num_frames": int(np.asarray(joints).shape[0]),
        "caption": caption,
    }
    if "features" in formats:
        files["features"] = save_features(out / f"{name}.npy", features, skel)
        info["feature_dim"] = skel.feature_dim
    if "joints" in formats:
        files["joints"] = save_joints(out / f"{name}.joints.npy", joints, skel)
    if "bvh" in formats:
        result = export_bvh(out / f"{name}.bvh", joints, skel, bvh_config)
        files["bvh"] = result.path
        info["bvh"] = {"units": result.units, "frame_time": result.frame_time, "max_error_m": result.max_error_m}
    info["files"] = {k: p.name for k, p in files.items()}
    sidecar = out / f"{name}.json"
    sidecar.write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    return ExportedMotion(files, sidecar, info)
