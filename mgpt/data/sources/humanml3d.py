"""The HumanML3D / KIT-ML folder layout, as users download it.

    <root>/new_joint_vecs/<id>.npy  (T, D) features      <root>/texts/<id>.txt  captions
    <root>/new_joints/<id>.npy      (T, J, 3) joints     <root>/Mean.npy, Std.npy
    <splits_dir or root>/train.txt, val.txt, test.txt, all.txt, train_val.txt  (one id a line)

"kit" is the same layout with the KIT skeleton (251-d features, 21 joints in mm, 12.5 fps).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mgpt.data.amass.engine import SIDECAR_DIR
from mgpt.data.records import MotionRecord, Rejected
from mgpt.data.sources.captions import read_caption_file
from mgpt.data.sources.common import (
    ItemRejected,
    SourceConfigError,
    check_finite,
    check_joints_shape,
    limit_lengths,
    load_npy,
    split_subclips,
)
from mgpt.motion.skeleton import get_skeleton

READ_CHOICES = ("features", "joints", "both")


@dataclass
class HumanML3DOptions:
    path: str = ""  # the dataset root (holding new_joint_vecs/, texts/ ...)
    skeleton: str = "humanml3d"  # "kit" for the KIT-ML folder
    # Split names to read, each from <splits_dir>/<name>.txt; None = every motion in the folder;
    # "auto" = the benchmark splits train/val/test when their files exist (as in a download), else
    # every motion.
    split: str | list[str] | None = "auto"
    splits_dir: str | None = None  # default: the root
    read: str = "features"  # "features", "joints" or "both"
    min_frames: int | None = None
    max_frames: int | None = None
    split_subclips: bool = True  # captions with a time span become their own records
    ids: list[str] = field(default_factory=list)  # restrict to these ids (after the split filter)


def load_mean_std(root: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The dataset's Mean.npy / Std.npy (raises SourceConfigError when absent or unreadable)."""
    root = Path(root)
    try:
        return np.load(root / "Mean.npy", allow_pickle=False), np.load(root / "Std.npy", allow_pickle=False)
    except (OSError, ValueError) as err:
        raise SourceConfigError(f"cannot read Mean.npy/Std.npy under {root}: {err}") from None


def read_split_ids(splits_dir: Path, name: str) -> list[str]:
    path = splits_dir / f"{name}.txt"
    if not path.is_file():
        raise SourceConfigError(f"split file {path} not found")
    return [line.strip() for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


AUTO_SPLITS = ("train", "val", "test")


def ids_by_split(splits_dir: Path, names: list[str]) -> tuple[list[tuple[str, str]], list[tuple[str, str, str]]]:
    """(id, split) in reading order, each id in the first split file that lists it, and the
    listings that conflict with it: (id, later split, split kept)."""
    kept: dict[str, str] = {}
    conflicts = []
    for name in names:
        for motion_id in read_split_ids(splits_dir, name):
            first = kept.setdefault(motion_id, name)
            if first != name:
                conflicts.append((motion_id, name, first))
    return list(kept.items()), conflicts


def split_conflicts(conflicts: list[tuple[str, str, str]], source: str) -> Iterator[Rejected]:
    for motion_id, split, first in conflicts:
        yield Rejected(
            motion_id, "split_conflict", source, f"listed in {first}.txt and {split}.txt; kept in {first}", split=split
        )


def _listed_ids(opts: HumanML3DOptions, root: Path) -> tuple[list[tuple[str, str | None]], list[tuple[str, str, str]]]:
    """(id, split) pairs in reading order, and the ids listed in a second split (see ids_by_split)."""
    splits_dir = Path(opts.splits_dir) if opts.splits_dir else root
    split = opts.split
    if split == "auto":
        standard = [name for name in AUTO_SPLITS if (splits_dir / f"{name}.txt").is_file()]
        split = standard or None
    if split is None:
        folder = root / ("new_joint_vecs" if opts.read != "joints" else "new_joints")
        return [(p.stem, None) for p in sorted(folder.glob("*.npy"))], []
    return ids_by_split(splits_dir, [split] if isinstance(split, str) else list(split))


def iter_records(opts: HumanML3DOptions) -> Iterator[MotionRecord | Rejected]:
    root = Path(opts.path)
    if not root.is_dir():
        raise SourceConfigError(f"HumanML3D folder {root} not found")
    # A rebuild from AMASS (data_pipelines.build_humanml3d) writes manifest.json last, next to its
    # per-unit records: the records without it are an interrupted rebuild.
    if (root / SIDECAR_DIR).is_dir() and not (root / "manifest.json").is_file():
        raise SourceConfigError(
            f"{root} is a rebuild from AMASS that has not finished (it has {SIDECAR_DIR}/ but no "
            "manifest.json): run data_pipelines.build_humanml3d again to complete it"
        )
    if opts.read not in READ_CHOICES:
        raise SourceConfigError(f"read must be one of {READ_CHOICES}, got {opts.read!r}")
    skel = get_skeleton(opts.skeleton)
    source = "kit" if skel.name == "kit" else "humanml3d"
    wanted = set(opts.ids)
    # One listing per folder instead of a stat per id: split files list ~29k ids.
    present = {sub: {p.stem for p in (root / sub).glob("*.npy")} for sub in ("new_joint_vecs", "new_joints")}
    listed, conflicts = _listed_ids(opts, root)
    yield from split_conflicts([c for c in conflicts if not wanted or c[0] in wanted], source)
    for motion_id, split in listed:
        if wanted and motion_id not in wanted:
            continue
        try:
            record = _read_one(root, motion_id, split, opts, skel, source, present)
        except ItemRejected as rej:
            yield Rejected(motion_id, rej.reason, source, rej.detail)
            continue
        yield from limit_lengths(split_subclips(record, opts.split_subclips), opts.min_frames, opts.max_frames)


def _read_one(
    root: Path,
    motion_id: str,
    split: str | None,
    opts: HumanML3DOptions,
    skel,
    source: str,
    present: dict[str, set[str]],
) -> MotionRecord:
    feat_path = root / "new_joint_vecs" / f"{motion_id}.npy"
    joint_path = root / "new_joints" / f"{motion_id}.npy"
    needed = [
        sub for sub, use in (("new_joint_vecs", opts.read != "joints"), ("new_joints", opts.read != "features")) if use
    ]
    absent = [sub for sub in needed if motion_id not in present[sub]]
    if absent:
        raise ItemRejected("missing_motion", f"{motion_id}.npy absent from {', '.join(absent)}")
    features = joints = None
    if opts.read != "joints":
        features = load_npy(feat_path)
        if features.ndim != 2 or features.shape[1] != skel.feature_dim:
            raise ItemRejected("bad_shape", f"{feat_path}: shape {features.shape}, expected (T, {skel.feature_dim})")
        check_finite(features, str(feat_path))
        features = features.astype(np.float32, copy=False)
    if opts.read != "features":
        joints = check_joints_shape(load_npy(joint_path), skel.num_joints, str(joint_path))
        check_finite(joints, str(joint_path))
        joints = joints.astype(np.float32, copy=False)
    if features is not None and joints is not None and len(features) != len(joints):
        raise ItemRejected("bad_shape", f"{motion_id}: {len(features)} feature frames but {len(joints)} joint frames")
    text = read_caption_file(root / "texts" / f"{motion_id}.txt")
    if text.reason:
        raise ItemRejected(text.reason, text.detail)
    meta = {"path": str(feat_path if features is not None else joint_path)}
    if text.bad_lines:
        meta["bad_caption_lines"] = text.bad_lines
    return MotionRecord(
        id=motion_id,
        source=source,
        fps=skel.fps,
        skeleton=skel.name,
        features=features,
        joints=joints,
        captions=text.captions,
        split=split,
        meta=meta,
    )
