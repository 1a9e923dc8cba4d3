"""KIT-ML annotations in JSON form, paired with a folder of joint arrays.

annotations.json: {id: {"path": AMASS path, "duration": s, "annotations": [{seg_id, text,
start, end}, ...]}}. The joints of motion `id` are `<joints_dir>/<id>.npy` or, failing that,
`<joints_dir>/<path>.npy` / `.npz` (the AMASS path, e.g. KIT/4/WalkingStraightForward01_poses).
A caption with start == 0 and end == duration covers the whole motion; others are sub-clips.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mgpt.data.records import Caption, MotionRecord, Rejected
from mgpt.data.sources.common import ItemRejected, SourceConfigError, limit_lengths, split_subclips
from mgpt.data.sources.from_joints import record_from_joints
from mgpt.data.sources.humanml3d import ids_by_split, split_conflicts
from mgpt.data.sources.joint_arrays import JointArrayOptions, load_joint_array
from mgpt.data.sources.windows import DEFAULT_MIN_FRAMES, DEFAULT_WINDOW_SECONDS, window_rule, windowed
from mgpt.motion.skeleton import get_skeleton

# Two annotation times closer than this (s) are the same instant (durations are rounded to 0.01).
_TIME_TOLERANCE = 1e-3


@dataclass
class KitJsonOptions:
    path: str = ""  # annotations.json
    joints_dir: str = ""  # folder of joint arrays
    skeleton: str = "kit"  # skeleton of the arrays: "kit" (21 joints, mm) or "humanml3d" (22, m)
    fps: float | None = None  # rate of the arrays; None = the skeleton's rate (12.5 kit, 20 humanml3d)
    units: str | None = None  # None = the skeleton's own units; else "m", "cm", "mm" or "auto"
    up_axis: str = "y"
    split: str | list[str] | None = None  # names of split files in splits_dir; None = every id
    splits_dir: str | None = None  # default: <annotations folder>/splits
    keep_joints: bool = False
    min_frames: int | None = None
    max_frames: int | None = None
    split_subclips: bool = True
    # Windowed import (mgpt/data/sources/windows.py): takes longer than the window are cut.
    window_seconds: float | None = DEFAULT_WINDOW_SECONDS  # None = off (a long take is then too_long)
    stride_seconds: float | None = None  # None = the window
    window_min_frames: int = DEFAULT_MIN_FRAMES  # shortest remainder kept as a last window


def _captions(entry: dict) -> list[Caption]:
    duration = float(entry.get("duration", 0.0))
    out = []
    for ann in entry.get("annotations", []):
        text = str(ann.get("text", "")).strip()
        if not text:
            continue
        start, end = float(ann.get("start", 0.0)), float(ann.get("end", 0.0))
        whole = abs(start) < _TIME_TOLERANCE and (abs(end - duration) < _TIME_TOLERANCE or end <= start)
        out.append(Caption(text=text) if whole else Caption(text=text, start=start, end=end))
    return out


def _joint_file(joints_dir: Path, motion_id: str, amass_path: str) -> Path | None:
    stems = [motion_id] + ([amass_path] if amass_path else [])
    for stem in stems:
        for suffix in (".npy", ".npz"):
            candidate = joints_dir / f"{stem}{suffix}"
            if candidate.is_file():
                return candidate
    return None


def iter_records(opts: KitJsonOptions) -> Iterator[MotionRecord | Rejected]:
    windows = window_rule(opts)
    ann_path = Path(opts.path)
    joints_dir = Path(opts.joints_dir)
    if not ann_path.is_file():
        raise SourceConfigError(f"annotation file {ann_path} not found")
    if not joints_dir.is_dir():
        raise SourceConfigError(f"joint folder {joints_dir} not found")
    try:
        annotations = json.loads(ann_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise SourceConfigError(f"{ann_path} is not valid UTF-8 JSON: {err}") from None
    skel = get_skeleton(opts.skeleton)
    default_units = "mm" if skel.name == "kit" else "m"
    array_opts = JointArrayOptions(
        fps=opts.fps or skel.fps, skeleton=skel.name, up_axis=opts.up_axis, units=opts.units or default_units
    )
    ids: list[tuple[str, str | None]] = [(k, None) for k in annotations]
    if opts.split is not None:
        splits_dir = Path(opts.splits_dir) if opts.splits_dir else ann_path.parent / "splits"
        ids, conflicts = ids_by_split(splits_dir, [opts.split] if isinstance(opts.split, str) else list(opts.split))
        yield from split_conflicts(conflicts, "kitml_json")
    for motion_id, split in ids:
        entry = annotations.get(motion_id)
        try:
            if entry is None:
                raise ItemRejected("missing_motion", f"split lists {motion_id}, which {ann_path.name} lacks")
            path = _joint_file(joints_dir, motion_id, str(entry.get("path", "")))
            if path is None:
                detail = f"no joint array for {motion_id} ({entry.get('path')}) in {joints_dir}"
                raise ItemRejected("missing_motion", detail)
            captions = _captions(entry)
            if not captions:
                raise ItemRejected("empty_caption", f"{motion_id} has no annotation text")
            joints, fps = load_joint_array(path, array_opts)
            record = record_from_joints(
                motion_id,
                "kitml_json",
                joints,
                fps,
                skel.name,
                captions,
                keep_joints=opts.keep_joints,
                split=split,
                meta={"path": str(path), "amass_path": entry.get("path"), "duration": entry.get("duration")},
            )
        except ItemRejected as rej:
            yield Rejected(motion_id, rej.reason, "kitml_json", rej.detail)
            continue
        records = windowed(split_subclips(record, opts.split_subclips), windows)
        yield from limit_lengths(records, opts.min_frames, opts.max_frames)
