"""BVH folders (e.g. the Bandai Namco mocap datasets) retargeted to the HumanML3D skeleton.

Per file: parse, forward kinematics in file units, map the rig's joints onto the 22 SMPL joints
(retarget.JointMap), bring them to Y-up metres, resample to 20 fps, compute the 263-d features.
Captions: a sidecar `<stem>.json` with Bandai {content, style} labels (cfg/ folder found next to
or above the data folder), else a sidecar `<stem>.txt` in the HumanML3D text format.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mgpt.data.records import Caption, MotionRecord, Rejected
from mgpt.data.sources.bandai_captions import clip_captions, read_labels
from mgpt.data.sources.captions import read_caption_file
from mgpt.data.sources.common import UNIT_SCALE, ItemRejected, SourceConfigError, limit_lengths, split_subclips
from mgpt.data.sources.from_joints import record_from_joints
from mgpt.data.sources.retarget import AUTO_RIG, JointMap, fitting_map, missing_report, to_metres_y_up
from mgpt.data.sources.windows import DEFAULT_MIN_FRAMES, DEFAULT_WINDOW_SECONDS, window_rule, windowed
from mgpt.motion.bvh import BvhClip, BvhError, read_bvh


@dataclass
class BvhOptions:
    path: str = ""  # a folder (searched recursively) or one .bvh file
    rig: str = AUTO_RIG  # the shipped map that fits each file, a shipped map's name, or a JSON map's path
    units: str | None = None  # None = the map's; "m", "cm", "mm" or "auto" (hip height)
    up_axis: str | None = None  # None = the map's; "y", "z" or "auto"
    cfg_dir: str | None = None  # Bandai label folder; None = <data>/cfg or <data>/../cfg
    captions_per_clip: int = 3
    require_captions: bool = True  # a clip without captions is rejected as missing_text
    keep_joints: bool = False
    min_frames: int | None = None
    max_frames: int | None = None
    split_subclips: bool = True
    # Windowed import (mgpt/data/sources/windows.py): takes longer than the window are cut.
    window_seconds: float | None = DEFAULT_WINDOW_SECONDS  # None = off (a long take is then too_long)
    stride_seconds: float | None = None  # None = the window
    window_min_frames: int = DEFAULT_MIN_FRAMES  # shortest remainder kept as a last window


def clip_fps(clip: BvhClip) -> float:
    """Frame rate, snapped to the integer that a rounded frame time (0.0333333) stands for."""
    fps = clip.fps
    return float(round(fps)) if abs(fps - round(fps)) < 1e-3 else fps


def retarget_clip(clip: BvhClip, joint_map: JointMap, units: str | None = None, up_axis: str | None = None):
    """(T, 22, 3) Y-up metre positions of a parsed clip through a joint map, plus the units and
    up axis used. Raises ItemRejected('bad_shape') when the rig lacks joints the map needs."""
    names = clip.skeleton.names
    missing = joint_map.missing_in(names)
    if missing:
        raise ItemRejected("bad_shape", f"rig lacks joints of map {joint_map.name!r}: {missing}")
    mapped = joint_map.apply(clip.joint_positions(), names)
    return to_metres_y_up(mapped, units or joint_map.units, up_axis or joint_map.up_axis)


def _find_cfg(root: Path, explicit: str | None) -> Path | None:
    if explicit:
        return Path(explicit)
    for candidate in (root / "cfg", root.parent / "cfg", root.parent.parent / "cfg"):
        if (candidate / "content_label.txt").is_file():
            return candidate
    return None


def iter_records(opts: BvhOptions) -> Iterator[MotionRecord | Rejected]:
    root = Path(opts.path)
    if root.is_file():
        files, base = [root], root.parent
    elif root.is_dir():
        files, base = sorted(root.rglob("*.bvh")), root
    else:
        raise SourceConfigError(f"BVH path {root} not found")
    if opts.units not in (None, "auto", *UNIT_SCALE) or opts.up_axis not in (None, "auto", "y", "z"):
        raise SourceConfigError(
            f"bad units {opts.units!r} or up_axis {opts.up_axis!r} (units m/cm/mm/auto, up_axis y/z/auto)"
        )
    windows = window_rule(opts)
    joint_maps = JointMap.shipped() if opts.rig == AUTO_RIG else [JointMap.load(opts.rig)]
    cfg = _find_cfg(base, opts.cfg_dir)
    labels = read_labels(cfg) if cfg is not None else None
    for path in files:
        motion_id = path.relative_to(base).with_suffix("").as_posix()
        try:
            record = _read_one(path, motion_id, joint_maps, labels, opts)
        except ItemRejected as rej:
            yield Rejected(motion_id, rej.reason, "bvh", rej.detail)
            continue
        records = windowed(split_subclips(record, opts.split_subclips), windows)
        yield from limit_lengths(records, opts.min_frames, opts.max_frames)


def _read_one(path: Path, motion_id: str, joint_maps: list[JointMap], labels, opts: BvhOptions) -> MotionRecord:
    captions, meta = _captions(path, labels, opts)
    try:
        clip = read_bvh(path)
        joint_map = _joint_map(joint_maps, clip.skeleton.names)
        joints, units, up_axis = retarget_clip(clip, joint_map, opts.units, opts.up_axis)
    except (BvhError, OSError) as err:  # parse or FK failure (retarget_clip raises ItemRejected itself)
        raise ItemRejected("unreadable", str(err)) from None
    meta.update(path=str(path), rig=joint_map.name, units=units, up_axis=up_axis, bvh_frames=clip.num_frames)
    return record_from_joints(
        motion_id, "bvh", joints, clip_fps(clip), "humanml3d", captions, keep_joints=opts.keep_joints, meta=meta
    )


def _joint_map(joint_maps: list[JointMap], names: list[str]) -> JointMap:
    """The one map asked for (retarget_clip names what the rig lacks), or the shipped one that fits."""
    if len(joint_maps) == 1:
        return joint_maps[0]
    found = fitting_map(joint_maps, names)
    if found is None:
        raise ItemRejected(
            "bad_shape",
            f"no shipped joint map fits this rig ({missing_report(joint_maps, names)}); "
            "give it a JSON joint map: --option rig=PATH (the format: mgpt/data/sources/retarget.py)",
        )
    return found


def _captions(path: Path, labels, opts: BvhOptions) -> tuple[list[Caption], dict]:
    label_file, text_file = path.with_suffix(".json"), path.with_suffix(".txt")
    if label_file.is_file():
        if labels is None:
            raise ItemRejected("missing_text", f"{label_file} needs cfg/content_label.txt and style_label.txt")
        return clip_captions(label_file, labels, opts.captions_per_clip)
    if text_file.is_file():
        text = read_caption_file(text_file)
        if text.reason:
            raise ItemRejected(text.reason, text.detail)
        return text.captions, ({"bad_caption_lines": text.bad_lines} if text.bad_lines else {})
    if opts.require_captions:
        raise ItemRejected("missing_text", f"no {label_file.name} or {text_file.name} next to {path.name}")
    return [], {}
