"""Read AMASS `.npz` sequences into Y-up 20 fps joint positions (T, 22, 3).

Follows how HumanML3D was built (docs/datasets.md): take every `int(mocap_framerate / 20)`-th frame, run
the SMPL-H model of the file's gender on the first 10 betas, keep the joints, and map AMASS's
Z-up (x, y, z) to (x, z, y). Bad files come back as `Rejected`, never as an exception; only a
missing or broken body model raises (it concerns every file, so the run must stop and say so).
"""

from __future__ import annotations

import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mgpt.data.records import Rejected
from mgpt.motion.skeleton import HUMANML3D

from .body_model import BodyModelBank, normalise_gender

TARGET_FPS = int(HUMANML3D.fps)  # AMASS is downsampled by a whole stride to HumanML3D's rate
NUM_BODY_JOINTS = 22
POSE_DIMS = 156  # 52 SMPL-H joints x 3 (root 0:3, body 3:66, hands 66:156)
REQUIRED_KEYS = ("poses", "trans", "mocap_framerate")
SOURCE_NAME = "amass"


@dataclass
class AmassSequence:
    """Joints of one AMASS file, Y up, at `fps`; `path` is relative to the AMASS root."""

    path: str
    joints: np.ndarray  # (T, 22, 3) float32
    fps: float
    source_fps: float
    stride: int
    gender: str
    meta: dict = field(default_factory=dict)

    @property
    def subdataset(self) -> str:
        return self.path.split("/", 1)[0]


def z_up_to_y_up(points: np.ndarray) -> np.ndarray:
    """(x, y, z) -> (x, z, y): the axis swap HumanML3D applied to AMASS joints."""
    return points[..., [0, 2, 1]]


def amass_stride(mocap_framerate: float, target_fps: int = TARGET_FPS) -> int:
    """Integer frame stride to reach ~target_fps (0 when the capture is slower than the target)."""
    return int(float(mocap_framerate) / target_fps)


def _load_arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files if k in (*REQUIRED_KEYS, "betas", "gender")}


def read_amass_file(
    path: str | Path,
    bank: BodyModelBank,
    root: str | Path | None = None,
    target_fps: int = TARGET_FPS,
) -> AmassSequence | Rejected:
    """One AMASS file as an AmassSequence, or a Rejected with the reason it cannot be used."""
    path = Path(path)
    rel = path.relative_to(root).as_posix() if root is not None else path.as_posix()
    try:
        arrays = _load_arrays(path)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        return Rejected(rel, "unreadable", SOURCE_NAME, f"{type(err).__name__}: {err}")
    missing = [k for k in REQUIRED_KEYS if k not in arrays]
    if missing:
        return Rejected(rel, "no_pose_data", SOURCE_NAME, f"lacks {', '.join(missing)}")
    poses, trans = arrays["poses"], arrays["trans"]
    if poses.ndim != 2 or poses.shape[1] < 66 or trans.shape != (poses.shape[0], 3):
        return Rejected(rel, "bad_shape", SOURCE_NAME, f"poses {poses.shape}, trans {trans.shape}")
    framerate = float(np.asarray(arrays["mocap_framerate"]).reshape(-1)[0])
    stride = amass_stride(framerate, target_fps)
    if stride < 1:
        return Rejected(rel, "unreadable", SOURCE_NAME, f"mocap_framerate {framerate} is below {target_fps} fps")
    poses, trans = poses[::stride], trans[::stride]
    if poses.shape[0] == 0:
        return Rejected(rel, "too_short", SOURCE_NAME, "no frames")
    if not (np.isfinite(poses).all() and np.isfinite(trans).all()):
        return Rejected(rel, "non_finite", SOURCE_NAME, "NaN or Inf in poses/trans")
    gender = normalise_gender(arrays["gender"]) if "gender" in arrays else "neutral"
    betas = arrays.get("betas")
    model = bank.get(gender)  # BodyModelMissing propagates: no file can be read without it
    joints = model.joints(poses, trans, betas)[:, :NUM_BODY_JOINTS]
    return AmassSequence(
        path=rel,
        joints=z_up_to_y_up(joints).astype(np.float32),
        fps=float(target_fps),
        source_fps=framerate,
        stride=stride,
        gender=gender,
        meta={"source_frames": int(arrays["poses"].shape[0])},
    )


def iter_amass_files(root: str | Path) -> Iterator[Path]:
    """Every `.npz` under an AMASS folder, sorted (sub-dataset/subject/file)."""
    yield from sorted(p for p in Path(root).rglob("*.npz") if p.is_file())


def resolve_amass_path(root: str | Path, rel: str) -> Path | None:
    """The file for an AMASS-relative path (with or without `.npz`), trying renamed sub-datasets."""
    rel = rel.removeprefix("./").removesuffix(".npz").removesuffix(".npy")
    head, _, tail = rel.partition("/")
    for name in (head, *SUBDATASET_RENAMES.get(head, ())):
        candidate = Path(root) / name / f"{tail}.npz"
        if candidate.is_file():
            return candidate
    return None


# HumanML3D's index.csv uses the AMASS sub-dataset names of 2021; later AMASS releases renamed
# some folders. A listed path is looked up under its own name first, then these.
SUBDATASET_RENAMES: dict[str, tuple[str, ...]] = {
    "BioMotionLab_NTroje": ("BMLrub",),
    "DFaust_67": ("DFaust",),
    "Eyes_Japan_Dataset": ("EyesJapanDataset",),
    "MPI_HDM05": ("HDM05",),
    "MPI_Limits": ("PosePrior",),
    "MPI_mosh": ("MoSh",),
    "SSM_synced": ("SSM",),
    "Transitions_mocap": ("Transitions",),
}
