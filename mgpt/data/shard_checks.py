"""Writer-side checks of MotionRecords, and the mirrored copies the writer can add.

Readers already reject what they can see is broken; these checks run again on whatever a reader
let through (a reader bug, or a kind of source without checks of its own), so a shard never holds
a sample the loader would choke on.

Besides shape, finiteness and length, every feature value must satisfy |x| <= MAX_ABS_FEATURE
(1e4). Real HumanML3D features stay below 40 (metres, radians, per-frame velocities) and KIT-ML's
below a few thousand (millimetres); a finite 1e30 from a broken export would otherwise pass and
blow up the statistics (Std) of the whole set. Such a motion is quarantined as `out_of_range`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from mgpt.data.records import Caption, MotionRecord, Rejected
from mgpt.motion.errors import UnknownSkeletonError
from mgpt.motion.features import joints_to_features
from mgpt.motion.mirror import mirror_caption, mirror_features, mirror_tokens
from mgpt.motion.skeleton import get_skeleton

MAX_ABS_FEATURE = 1e4


def feature_dim_of(skeleton: str) -> int | None:
    """Feature size of a known skeleton; None for a skeleton the motion room does not know."""
    try:
        return int(get_skeleton(skeleton).feature_dim)
    except UnknownSkeletonError:
        return None


@dataclass
class CheckLimits:
    min_frames: int
    max_frames: int
    require_captions: bool


@dataclass
class CheckedRecord:
    """A record that passed: features to write and the captions kept."""

    record: MotionRecord
    features: np.ndarray  # (T, D) float32
    captions: list[Caption]


def _features_of(record: MotionRecord) -> np.ndarray | Rejected:
    def reject(reason: str, detail: str) -> Rejected:
        return Rejected(id=record.id, reason=reason, source=record.source, detail=detail)

    if record.features is not None:
        feats = np.asarray(record.features)
        if feats.ndim != 2:
            return reject("bad_shape", f"features must be (T, D), got {feats.shape}")
        if not np.issubdtype(feats.dtype, np.number):
            return reject("bad_shape", f"features have dtype {feats.dtype}")
        return feats.astype(np.float32, copy=False)
    if record.joints is None:
        return reject("bad_shape", "record has neither features nor joints")
    joints = np.asarray(record.joints)
    if joints.ndim != 3 or joints.shape[2] != 3:
        return reject("bad_shape", f"joints must be (T, J, 3), got {joints.shape}")
    if not np.isfinite(joints).all():
        return reject("non_finite", "joints contain NaN or Inf")
    if joints.shape[0] < 2:
        return reject("too_short", f"{joints.shape[0]} joint frames cannot give features")
    try:
        return np.asarray(joints_to_features(joints, skeleton=record.skeleton), dtype=np.float32)
    except ValueError as exc:  # wrong joint count for the skeleton and the like
        return reject("bad_shape", f"joints_to_features failed: {exc}")


def check_record(
    record: MotionRecord, limits: CheckLimits, expected_skeleton: str, dropped: Counter
) -> CheckedRecord | Rejected:
    """The record with its features and usable captions, or why it cannot be written.

    Captions with empty text, or whose sub-clip [start*fps, end*fps) has fewer than min_frames
    frames inside the motion, are left out and counted in `dropped` by reason; a record that had
    captions but keeps none is rejected as empty_caption.
    """

    def reject(reason: str, detail: str) -> Rejected:
        return Rejected(id=record.id, reason=reason, source=record.source, detail=detail)

    if record.skeleton != expected_skeleton:
        return reject("bad_shape", f"skeleton {record.skeleton!r} differs from the shard set's {expected_skeleton!r}")
    feats = _features_of(record)
    if isinstance(feats, Rejected):
        return feats
    dim = feature_dim_of(record.skeleton)
    if dim is not None and feats.shape[1] != dim:
        return reject("bad_shape", f"feature size {feats.shape[1]} != {dim} for skeleton {record.skeleton}")
    if not np.isfinite(feats).all():
        return reject("non_finite", "features contain NaN or Inf")
    peak = float(np.abs(feats).max()) if feats.size else 0.0
    if peak > MAX_ABS_FEATURE:
        return reject("out_of_range", f"a feature value reaches |x| = {peak:.3g}, beyond {MAX_ABS_FEATURE:g}")
    frames = feats.shape[0]
    if frames < limits.min_frames:
        return reject("too_short", f"{frames} frames < min_frames {limits.min_frames}")
    if frames > limits.max_frames:
        return reject("too_long", f"{frames} frames > max_frames {limits.max_frames}")
    if not (record.fps > 0 and np.isfinite(record.fps)):
        return reject("bad_shape", f"fps {record.fps!r} is not a positive number")

    kept: list[Caption] = []
    for cap in record.captions:
        if not cap.text.strip():
            dropped["empty_text"] += 1
            continue
        if not cap.whole:
            first, stop = int(cap.start * record.fps), min(int(cap.end * record.fps), frames)
            if stop - first < limits.min_frames:
                dropped["subclip_too_short"] += 1
                continue
        kept.append(cap)
    if record.captions and not kept:
        return reject("empty_caption", f"none of {len(record.captions)} captions is usable")
    if limits.require_captions and not kept:
        return reject("missing_text", "record has no caption and captions are required")
    return CheckedRecord(record=record, features=feats, captions=kept)


def mirror_id(sample_id: str) -> str:
    return "M" + sample_id


def mirrored(checked: CheckedRecord) -> CheckedRecord:
    """The left/right mirrored copy (id M<id>), captions with 'left' and 'right' swapped."""
    rec = checked.record
    feats = np.asarray(mirror_features(checked.features, skeleton=rec.skeleton), dtype=np.float32)
    caps = [
        Caption(text=mirror_caption(c.text), tokens=mirror_tokens(c.tokens), start=c.start, end=c.end)
        for c in checked.captions
    ]
    meta = {"mirror_of": rec.id, **{k: rec.meta[k] for k in ("origin", "clip_frames") if k in rec.meta}}
    if "parent" in rec.meta:  # the mirror of a window is the window of the mirrored take
        meta["parent"] = mirror_id(rec.meta["parent"])
    twin = MotionRecord(
        id=mirror_id(rec.id),
        source=rec.source,
        fps=rec.fps,
        skeleton=rec.skeleton,
        captions=caps,
        split=rec.split,
        meta=meta,
    )
    return CheckedRecord(record=twin, features=feats, captions=caps)
