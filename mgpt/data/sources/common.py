"""Helpers every reader shares: safe array loading, checks that become rejections, resampling,
units and up axis, and cutting captioned sub-clips out of a motion."""

from __future__ import annotations

import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from mgpt.data.records import Caption, MotionRecord, Rejected


class SourceConfigError(ValueError):
    """Options of a source that cannot work (missing folder, unknown kind, bad value)."""


class ItemRejected(Exception):
    """Raised inside a reader to turn the item at hand into a `Rejected`; never leaves a reader."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def load_npy(path: Path) -> np.ndarray:
    """np.load a .npy with pickles refused; any failure becomes ItemRejected('unreadable')."""
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ItemRejected("missing_motion", f"no file {path}") from None
    except (ValueError, OSError, EOFError) as err:
        raise ItemRejected("unreadable", f"{path}: {err}") from None
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu":
        raise ItemRejected("unreadable", f"{path}: not a numeric array")
    return arr


def load_npz(path: Path) -> dict[str, np.ndarray]:
    """All arrays of an .npz (pickles refused); failure becomes ItemRejected('unreadable')."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as err:
        raise ItemRejected("unreadable", f"{path}: {err}") from None


def check_finite(arr: np.ndarray, what: str) -> None:
    if not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr)).sum())
        raise ItemRejected("non_finite", f"{what}: {bad} NaN/Inf values")


def check_joints_shape(arr: np.ndarray, num_joints: int, what: str) -> np.ndarray:
    if arr.ndim == 2 and arr.shape[1] == num_joints * 3:
        arr = arr.reshape(arr.shape[0], num_joints, 3)  # flat (T, J*3) files are common too
    if arr.ndim != 3 or arr.shape[1:] != (num_joints, 3):
        raise ItemRejected("bad_shape", f"{what}: shape {arr.shape}, expected (T, {num_joints}, 3)")
    return arr


def check_length(num_frames: int, min_frames: int | None, max_frames: int | None, what: str) -> None:
    if num_frames == 0 or (min_frames is not None and num_frames < min_frames):
        raise ItemRejected("too_short", f"{what}: {num_frames} frames < minimum {min_frames or 1}")
    if max_frames is not None and num_frames > max_frames:
        raise ItemRejected("too_long", f"{what}: {num_frames} frames > maximum {max_frames}")


def resample_linear(arr: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """Resample along axis 0 by linear interpolation in time.

    Output frame k sits at time k / dst_fps and is interpolated between the two input frames
    around it; the output stops at the last input frame's time, so T frames at src_fps give
    floor((T - 1) * dst_fps / src_fps) + 1 frames (60 -> 20 fps keeps every third frame exactly).
    """
    if src_fps <= 0 or dst_fps <= 0:
        raise ValueError(f"frame rates must be positive, got {src_fps} -> {dst_fps}")
    if abs(src_fps - dst_fps) < 1e-6 * dst_fps or arr.shape[0] < 2:
        return arr
    num_out = int(np.floor((arr.shape[0] - 1) * dst_fps / src_fps + 1e-6)) + 1
    pos = np.arange(num_out) * (src_fps / dst_fps)  # fractional input frame of each output frame
    lo = np.minimum(np.floor(pos).astype(np.int64), arr.shape[0] - 1)
    hi = np.minimum(lo + 1, arr.shape[0] - 1)
    w = (pos - lo).reshape((-1,) + (1,) * (arr.ndim - 1))
    return ((1.0 - w) * arr[lo] + w * arr[hi]).astype(arr.dtype, copy=False)


UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}


def guess_units(hip_height: float) -> str:
    """Units from a standing hip height (~0.9 m): metres below 5, centimetres below 250, else mm."""
    if hip_height < 5.0:
        return "m"
    return "cm" if hip_height < 250.0 else "mm"


def to_y_up(joints: np.ndarray, up_axis: str) -> np.ndarray:
    """Rotate joints to Y-up. 'z': (x, y, z) -> (-x, z, y), the proper rotation HumanML3D applies
    to Z-up AMASS data (its swap of y and z followed by negating x)."""
    if up_axis == "y":
        return joints
    if up_axis == "z":
        return np.stack([-joints[..., 0], joints[..., 2], joints[..., 1]], axis=-1)
    raise SourceConfigError(f"up_axis must be 'y' or 'z', got {up_axis!r}")


def split_subclips(record: MotionRecord, split: bool) -> list[MotionRecord | Rejected]:
    """Records for a motion and its captioned sub-clips.

    Whole-motion captions stay on the motion; each caption with a time span [start, end) s
    becomes its own record `<id>#<first>_<last>` cut at [start*fps, end*fps) frames (HumanML3D's
    rule), with the span kept in meta['clip_seconds'] and the caption re-timed as whole. A motion
    whose captions are all spans is represented by its sub-clips only (meta 'parent' links them).
    With split=False the record keeps every caption with its times.
    """
    if not split or all(c.whole for c in record.captions):
        return [record]
    whole = [c for c in record.captions if c.whole]
    out: list[MotionRecord | Rejected] = [replace(record, captions=whole)] if whole else []
    for cap in record.captions:
        if cap.whole:
            continue
        first = int(cap.start * record.fps)
        last = min(int(cap.end * record.fps), record.num_frames)
        sub_id = f"{record.id}#{first}_{last}"
        if last - first < 1:
            out.append(Rejected(sub_id, "too_short", record.source, f"caption span {cap.start}-{cap.end} s is empty"))
            continue
        meta = dict(record.meta, parent=record.id, clip_seconds=(cap.start, cap.end), clip_frames=(first, last))
        out.append(
            replace(
                record,
                id=sub_id,
                features=None if record.features is None else record.features[first:last],
                joints=None if record.joints is None else record.joints[first:last],
                captions=[Caption(text=cap.text, tokens=list(cap.tokens))],
                meta=meta,
            )
        )
    return out


def limit_lengths(records: list[MotionRecord | Rejected], min_frames: int | None, max_frames: int | None):
    """Apply the length limits to records made by split_subclips (sub-clips are shorter)."""
    for rec in records:
        if isinstance(rec, MotionRecord):
            try:
                check_length(rec.num_frames, min_frames, max_frames, rec.id)
            except ItemRejected as rej:
                yield Rejected(rec.id, rej.reason, rec.source, rej.detail)
                continue
        yield rec
