"""Build procedural motions into a folder laid out exactly like a downloaded HumanML3D.

```
out/
  new_joint_vecs/<id>.npy  (T, 263) float32    joints_to_features of the generated joints
  new_joints/<id>.npy      (T, 22, 3) float32  features_to_joints of those features
  texts/<id>.txt           caption#word/POS ...#start#end, one caption a line
  Mean.npy Std.npy         (263,) over the train split (HumanML3D's grouped std)
  train.txt val.txt test.txt train_val.txt all.txt
  procedural_meta.jsonl    one JSON object a line: id, family, side, speed, ..., segments
  manifest.json            producer, settings and counts (no timestamps: reruns are byte-identical)
```

The folder is locked, built beside `out` and moved into place when complete (manifest.json
last; mgpt/data/build_output.py), so a killed build leaves the old folder or none.
"""

from __future__ import annotations

import json
import multiprocessing
from collections import Counter
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from mgpt.data.build_output import StagedOutput
from mgpt.data.procedural.actions import FAMILY_NAMES
from mgpt.data.procedural.generator import ProceduralConfig, motion_id, plan_joints, plan_motion, split_ids
from mgpt.data.procedural.kinematics import FPS, target_offsets
from mgpt.data.records import Caption, MotionRecord
from mgpt.motion import features_to_joints, joints_to_features
from mgpt.motion.normalizer import Normalizer, feature_groups

GENERATOR_VERSION = 1
SPLIT_NAMES = ("train", "val", "test", "train_val", "all")
_OWNED_DIRS = ("new_joint_vecs", "new_joints", "texts")


class ProceduralBuildError(RuntimeError):
    """The output folder cannot be written, or a generated motion is invalid."""


def caption_to_line(caption: Caption) -> str:
    """One line of a HumanML3D texts file."""
    return f"{caption.text}#{' '.join(caption.tokens)}#{float(caption.start)!r}#{float(caption.end)!r}"


def make_record(index: int, cfg: ProceduralConfig, offsets: np.ndarray) -> MotionRecord:
    """Motion `index` as a record: float32 features, recovered joints, captions and metadata."""
    plan = plan_motion(index, cfg)
    joints = plan_joints(plan, offsets)
    features = np.asarray(joints_to_features(joints), dtype=np.float32)
    recovered = np.asarray(features_to_joints(features), dtype=np.float32)
    if not (np.isfinite(features).all() and np.isfinite(recovered).all()):
        raise ProceduralBuildError(f"motion {plan.id} ({plan.family}) has NaN/Inf values")
    return MotionRecord(
        id=plan.id,
        source="procedural",
        fps=FPS,
        features=features,
        joints=recovered,
        captions=plan.captions,
        meta=plan.meta(),
    )


def iter_records(cfg: ProceduralConfig) -> Iterator[MotionRecord]:
    """The procedural motions in id order, in memory, with their split set (no files written)."""
    cfg.validate()
    offsets = target_offsets()
    ids = [motion_id(i, cfg.num_motions) for i in range(cfg.num_motions)]
    splits = split_ids(ids, cfg)
    split_of = {i: name for name in ("train", "val", "test") for i in splits[name]}
    for i in range(cfg.num_motions):
        rec = make_record(i, cfg, offsets)
        rec.split = split_of[rec.id]
        yield rec


# Worker state: the offsets and settings are sent once per process, not once per motion.
_WORKER: dict[str, Any] = {}


def _init_worker(cfg: ProceduralConfig, offsets: np.ndarray) -> None:
    _WORKER.update(cfg=cfg, offsets=offsets)


def _build_one(index: int) -> MotionRecord:
    return make_record(index, _WORKER["cfg"], _WORKER["offsets"])


def _records(cfg: ProceduralConfig, offsets: np.ndarray) -> Iterator[MotionRecord]:
    if cfg.workers == 1:
        yield from (make_record(i, cfg, offsets) for i in range(cfg.num_motions))
        return
    with multiprocessing.get_context().Pool(cfg.workers, _init_worker, (cfg, offsets)) as pool:
        # imap keeps id order, so the output does not depend on the worker count.
        yield from pool.imap(_build_one, range(cfg.num_motions), chunksize=16)


def build_folder(cfg: ProceduralConfig, out: str | Path, overwrite: bool = False) -> dict[str, Any]:
    """Generate `cfg.num_motions` motions into `out` (HumanML3D layout); returns the manifest.
    `overwrite` replaces a folder holding an earlier build (manifest.json)."""
    cfg.validate()
    with StagedOutput(out, overwrite, ProceduralBuildError, "procedural build") as output:
        manifest = _write_folder(cfg, output.staging)
        output.commit()
    return manifest


def _write_folder(cfg: ProceduralConfig, out: Path) -> dict[str, Any]:
    for name in _OWNED_DIRS:
        (out / name).mkdir()
    offsets = target_offsets()
    metas, families, frames, captions = [], Counter(), 0, 0
    for rec in _records(cfg, offsets):
        np.save(out / "new_joint_vecs" / f"{rec.id}.npy", rec.features)
        np.save(out / "new_joints" / f"{rec.id}.npy", rec.joints)
        (out / "texts" / f"{rec.id}.txt").write_text("\n".join(caption_to_line(c) for c in rec.captions) + "\n")
        metas.append(rec.meta)
        families.update(rec.meta["families"])
        frames += rec.num_frames
        captions += len(rec.captions)
    ids = [m["id"] for m in metas]
    splits = split_ids(ids, cfg)
    for name in SPLIT_NAMES:
        (out / f"{name}.txt").write_text("".join(f"{i}\n" for i in splits[name]))
    split_of = {i: name for name in ("train", "val", "test") for i in splits[name]}
    for meta in metas:
        meta["split"] = split_of[meta["id"]]
    (out / "procedural_meta.jsonl").write_text("".join(json.dumps(m, sort_keys=True) + "\n" for m in metas))
    # Statistics stream over the written train files instead of holding every clip in memory.
    train_clips = (np.load(out / "new_joint_vecs" / f"{i}.npy", allow_pickle=False) for i in splits["train"])
    Normalizer.fit(train_clips, groups=feature_groups("humanml3d")).save(out)
    settings = asdict(cfg)
    settings.pop("workers")  # does not change the output
    manifest = {
        "producer": "mgpt.data.procedural",
        "generator_version": GENERATOR_VERSION,
        "skeleton": "humanml3d",
        "fps": FPS,
        "config": settings,
        "counts": {
            "motions": len(ids),
            "captions": captions,
            "frames": frames,
            "splits": {name: len(splits[name]) for name in SPLIT_NAMES},
            "families": {name: families[name] for name in FAMILY_NAMES if families[name]},
        },
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return manifest
