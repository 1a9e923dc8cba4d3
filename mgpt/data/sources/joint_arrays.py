"""AMASS-style joint arrays: `.npy` / `.npz` files of shape (T, J, 3) at a stated frame rate.

The frame rate is the `fps` option, else an `fps` or `mocap_framerate` array inside an .npz.
Arrays are brought to Y-up metres (or mm for KIT), resampled to the skeleton's rate by linear
interpolation in time (see common.resample_linear) and turned into features.
Captions (optional): a sidecar `<stem>.txt` in the HumanML3D text format, or a CSV
(`id,text[,start,end]`) / JSON (`{id: text | [text | {text, start, end}, ...]}`) mapping whose
ids are the file paths relative to the folder, without suffix ("sub/clip" for sub/clip.npz).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mgpt.data.records import Caption, MotionRecord, Rejected
from mgpt.data.sources.captions import CaptionFormatError, parse_caption_line, read_caption_file
from mgpt.data.sources.common import (
    UNIT_SCALE,
    ItemRejected,
    SourceConfigError,
    check_joints_shape,
    guess_units,
    limit_lengths,
    load_npy,
    load_npz,
    split_subclips,
    to_y_up,
)
from mgpt.data.sources.from_joints import record_from_joints
from mgpt.data.sources.windows import DEFAULT_MIN_FRAMES, DEFAULT_WINDOW_SECONDS, window_rule, windowed
from mgpt.motion.skeleton import get_skeleton

JOINT_KEYS = ("joints", "positions", "joint_positions", "jtr")
FPS_KEYS = ("fps", "mocap_framerate", "mocap_frame_rate")


@dataclass
class JointArrayOptions:
    path: str = ""  # a folder (searched recursively) or one file
    fps: float | None = None  # frame rate of the arrays; None = read it from the .npz
    skeleton: str = "humanml3d"
    array_key: str | None = None  # key of the joints in an .npz; None = first of JOINT_KEYS
    up_axis: str = "y"  # "z" for Z-up data such as raw AMASS
    units: str = "m"  # "m", "cm", "mm" or "auto" (from the hip height of frame 0)
    captions: str | None = None  # CSV or JSON mapping; None = sidecar .txt files
    require_captions: bool = False  # True: a motion without captions is rejected (missing_text)
    keep_joints: bool = False
    min_frames: int | None = None
    max_frames: int | None = None
    split_subclips: bool = True
    # Windowed import (mgpt/data/sources/windows.py): takes longer than the window are cut.
    window_seconds: float | None = DEFAULT_WINDOW_SECONDS  # None = off (a long take is then too_long)
    stride_seconds: float | None = None  # None = the window
    window_min_frames: int = DEFAULT_MIN_FRAMES  # shortest remainder kept as a last window


def load_caption_mapping(path: str | Path) -> dict[str, list[Caption]]:
    """Captions by id from a CSV (columns id, text, optional start, end) or a JSON mapping."""
    path = Path(path)
    if not path.is_file():
        raise SourceConfigError(f"caption mapping {path} not found")
    out: dict[str, list[Caption]] = {}
    try:
        if path.suffix.lower() == ".json":
            for key, value in json.loads(path.read_text(encoding="utf-8")).items():
                items = [value] if isinstance(value, (str, dict)) else list(value)
                out[str(key)] = [_caption_from_json(item) for item in items]
        else:
            with path.open(newline="", encoding="utf-8") as fh:
                for row in csv.DictReader(fh):
                    start, end = float(row.get("start") or 0), float(row.get("end") or 0)
                    out.setdefault(row["id"].strip(), []).append(Caption(row["text"].strip(), start=start, end=end))
    except (KeyError, ValueError, TypeError, CaptionFormatError) as err:
        raise SourceConfigError(f"caption mapping {path} is malformed: {err}") from None
    return out


def _caption_from_json(item) -> Caption:
    if isinstance(item, str):
        return parse_caption_line(item)
    return Caption(text=str(item["text"]).strip(), start=float(item.get("start", 0)), end=float(item.get("end", 0)))


def _find_files(root: Path) -> list[Path]:
    if root.is_file():
        return [root]
    if not root.is_dir():
        raise SourceConfigError(f"joint array path {root} not found")
    return sorted(p for p in root.rglob("*") if p.suffix.lower() in (".npy", ".npz") and p.is_file())


def iter_records(opts: JointArrayOptions) -> Iterator[MotionRecord | Rejected]:
    if opts.units not in (*UNIT_SCALE, "auto"):
        raise SourceConfigError(f"units must be one of {(*UNIT_SCALE, 'auto')}, got {opts.units!r}")
    windows = window_rule(opts)
    root = Path(opts.path)
    files = _find_files(root)
    mapping = load_caption_mapping(opts.captions) if opts.captions else None
    base = root if root.is_dir() else root.parent
    for path in files:
        motion_id = path.relative_to(base).with_suffix("").as_posix()
        try:
            joints, fps = load_joint_array(path, opts)
            captions, bad_lines = _captions(path, motion_id, mapping, opts.require_captions)
            record = record_from_joints(
                motion_id,
                "joints",
                joints,
                fps,
                opts.skeleton,
                captions,
                keep_joints=opts.keep_joints,
                meta={"path": str(path), **({"bad_caption_lines": bad_lines} if bad_lines else {})},
            )
        except ItemRejected as rej:
            yield Rejected(motion_id, rej.reason, "joints", rej.detail)
            continue
        records = windowed(split_subclips(record, opts.split_subclips), windows)
        yield from limit_lengths(records, opts.min_frames, opts.max_frames)


def load_joint_array(path: Path, opts: JointArrayOptions) -> tuple[np.ndarray, float]:
    skel = get_skeleton(opts.skeleton)
    fps = opts.fps
    if path.suffix.lower() == ".npz":
        arrays = load_npz(path)
        keys = [opts.array_key] if opts.array_key else [k for k in JOINT_KEYS if k in arrays]
        if not keys or keys[0] not in arrays:
            if set(arrays) <= {"betas", "gender", "surface_model_type"}:
                raise ItemRejected("no_pose_data", f"{path}: shape-only file (keys {sorted(arrays)})")
            hint = "set array_key"
            if "poses" in arrays:
                hint = "SMPL parameters need a body model first; give joint positions"
            raise ItemRejected("bad_shape", f"{path}: no joint array (keys {sorted(arrays)}; {hint})")
        joints = arrays[keys[0]]
        if fps is None:
            found = [float(np.asarray(arrays[k]).reshape(-1)[0]) for k in FPS_KEYS if k in arrays]
            fps = found[0] if found else None
    else:
        joints = load_npy(path)
    if fps is None or not fps > 0:
        raise ItemRejected("unreadable", f"{path}: frame rate unknown (set the fps option)")
    joints = check_joints_shape(np.asarray(joints), skel.num_joints, str(path))
    if joints.dtype.kind not in "fiu":
        raise ItemRejected("unreadable", f"{path}: joints are not numeric")
    joints = to_y_up(joints.astype(np.float64), opts.up_axis)
    units = opts.units
    if units == "auto":
        units = guess_units(float(joints[0, 0, 1] - joints[0, :, 1].min()))
    scale = UNIT_SCALE[units] * (1000.0 if skel.name == "kit" else 1.0)
    return joints * scale, fps


def _captions(path: Path, motion_id: str, mapping, required: bool) -> tuple[list[Caption], list[str]]:
    """The motion's captions, and the malformed lines of its caption file that were left out."""
    if mapping is not None:
        caps = mapping.get(motion_id, [])
        if not caps and required:
            raise ItemRejected("missing_text", f"{motion_id} is not in the caption mapping")
        return caps, []
    sidecar = path.with_suffix(".txt")
    if not sidecar.exists() and not required:
        return [], []
    text = read_caption_file(sidecar)
    if text.reason:
        raise ItemRejected(text.reason, text.detail)
    return text.captions, text.bad_lines
