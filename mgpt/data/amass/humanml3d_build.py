"""Rebuild HumanML3D (with index.csv) or any AMASS subset (without) into the HumanML3D layout.

Output folder: new_joints/, new_joint_vecs/, texts/, Mean.npy, Std.npy, split files, and
build_report.{json,md} with counts per sub-dataset and per reason. The heavy work is per input
file in `engine.process_unit`; this module plans the units and finishes the folder.

The folder is built in place, so that a second run resumes (each unit's files are written
atomically and verified by its sidecar). A build holds a lock on the folder for its whole run (a
second build of the same folder refuses), removes manifest.json before it changes anything and
writes it back, atomically, as its last step: a folder whose build was killed has `.build/` but no
manifest.json, and the HumanML3D reader refuses it until a build finishes.
"""

from __future__ import annotations

import json
import os
import shutil
from collections import defaultdict
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from mgpt.data.build_output import BuildLock
from mgpt.motion.normalizer import Normalizer, feature_groups
from mgpt.motion.skeleton import HUMANML3D
from mgpt.progress import progress

from .body_model import GENDERS, MODEL_FILE_NAMES, AmassError, BodyModelMissing, body_model_path, smplh_folder
from .checks import BuildReport, check_outputs, write_report
from .conventions import HUMANACT12
from .engine import BuildUnit, ClipSpec, UnitSettings, run_units, sha256_file, unit_key
from .index import IndexEntry, read_index
from .reader import TARGET_FPS, resolve_amass_path
from .subsets import units_from_folder, window_frames

SPLIT_NAMES = ("train", "val", "test", "all", "train_val")
MANIFEST = "manifest.json"


class BuildInputError(AmassError):
    """A folder or file given to the build does not exist or has the wrong kind."""


@dataclass
class BuildConfig:
    amass: str  # AMASS root: <amass>/<SubDataset>/<subject>/<name>_poses.npz
    body_models: str  # <body_models>/smplh/{male,female,neutral}/model.npz
    out: str
    index: str | None = None  # HumanML3D index.csv; None = own subset (every .npz under amass)
    texts: str | None = None  # folder of <id>.txt HumanML3D caption files
    splits: str | None = None  # folder with train.txt ...; default: the index.csv folder
    humanact12: str | None = None  # folder of HumanAct12 joint arrays (.npy, 20 fps, Y up)
    workers: int = 1
    fps: int = TARGET_FPS
    mirror: bool = True
    min_frames: int = HUMANML3D.min_frames  # outside [min_frames, max_frames] is reported, not dropped
    max_frames: int = HUMANML3D.max_frames
    bone_std_tolerance: float = 1e-4  # metres; bone lengths must be constant over a motion
    # own subsets only
    # Cut sequences longer than this into windows (None = keep them whole); builds with an index
    # take the index's cuts and no windows (data_pipelines/build_humanml3d.py defaults it accordingly).
    window_seconds: float | None = None
    stride_seconds: float | None = None  # hop between windows (default: window_seconds)
    captions: str | None = None  # CSV or JSON captions (e.g. KIT-ML annotations.json)


def read_text_lines(texts: Path | None, motion_id: str) -> list[str] | None:
    """Caption lines of texts/<id>.txt (None when absent or not UTF-8: reported as missing_text)."""
    if texts is None or not (texts / f"{motion_id}.txt").is_file():
        return None
    try:
        raw = (texts / f"{motion_id}.txt").read_text(encoding="utf-8")
    except UnicodeDecodeError:
        return None
    return [line.rstrip("\r") for line in raw.split("\n") if line.strip()]


def _humanact12_path(root: str | None, entry: IndexEntry) -> str | None:
    if root is None:
        return None
    name = entry.rel_path.split("/")[-1] + ".npy"
    for candidate in (Path(root) / name, Path(root) / HUMANACT12 / name):
        if candidate.is_file():
            return str(candidate)
    return None


def units_from_index(cfg: BuildConfig) -> list[BuildUnit]:
    """One unit per source file of index.csv, with all its rows as clips (file order kept)."""
    texts = Path(cfg.texts) if cfg.texts else None
    grouped: dict[str, list[IndexEntry]] = defaultdict(list)
    for entry in read_index(cfg.index):
        grouped[entry.rel_path].append(entry)
    units = []
    for rel, entries in grouped.items():
        first = entries[0]
        if first.is_humanact12:
            kind, path = HUMANACT12, _humanact12_path(cfg.humanact12, first)
        else:
            found = resolve_amass_path(cfg.amass, rel)
            kind, path = "amass", (str(found) if found else None)
        clips = [
            ClipSpec(
                e.motion_id,
                e.start_frame,
                e.end_frame,
                read_text_lines(texts, e.motion_id),
                read_text_lines(texts, f"M{e.motion_id}"),
            )
            for e in entries
        ]
        units.append(BuildUnit(unit_key(rel), first.source_path, first.subdataset, path, kind, clips))
    return units


def _check_inputs(cfg: BuildConfig) -> None:
    for name in ("amass", "body_models"):
        if not Path(getattr(cfg, name)).is_dir():
            raise BuildInputError(f"--{name.replace('_', '-')} {getattr(cfg, name)} is not a folder")
    if cfg.index and (cfg.window_seconds is not None or cfg.captions):
        raise BuildInputError("--window-seconds and --captions are for builds without --index")
    for name in ("texts", "splits", "humanact12"):
        if getattr(cfg, name) and not Path(getattr(cfg, name)).is_dir():
            raise BuildInputError(f"--{name} {getattr(cfg, name)} is not a folder")
    if cfg.window_seconds is not None:
        window, stride = window_frames(cfg)
        if window < 2 or stride < 1:
            raise BuildInputError("--window-seconds must give at least 2 frames and --stride-seconds at least 1")
    if not any(_model_present(cfg.body_models, g) for g in GENDERS):
        folder = smplh_folder(cfg.body_models).resolve()
        wanted = ", ".join(str(folder / g / MODEL_FILE_NAMES[0]) for g in GENDERS)
        raise BodyModelMissing(
            f"no SMPL-H body model under {cfg.body_models}. Put the AMASS SMPL-H model files at {wanted} "
            "(the 'Extended SMPL+H model' from the MANO website, as AMASS distributes it; each sequence uses "
            "the model of its gender)."
        )


def _model_present(root: str, gender: str) -> bool:
    try:
        body_model_path(root, gender)
    except AmassError:
        return False
    return True


def _split_folder(cfg: BuildConfig) -> Path | None:
    if cfg.splits:
        return Path(cfg.splits)
    if cfg.index and (Path(cfg.index).parent / "train.txt").is_file():
        return Path(cfg.index).parent
    return None


def copy_splits(folder: Path | None, out: Path) -> dict[str, list[str]]:
    """Copy the split files that exist; returns their ids."""
    splits = {}
    if folder is None:
        return splits
    for name in SPLIT_NAMES:
        src = folder / f"{name}.txt"
        if src.is_file():
            shutil.copyfile(src, out / f"{name}.txt")
            splits[name] = [line.strip() for line in src.read_text(encoding="utf-8").splitlines() if line.strip()]
    return splits


def _write_stats(out: Path, splits: dict[str, list[str]], report: BuildReport, skeleton: str = "humanml3d") -> None:
    """Mean.npy / Std.npy over the written motions of the train split (all written ones without a split)."""
    written = set(report.written_ids())
    chosen, report.stats_over = sorted(written & set(splits.get("train", []))), "train split"
    if not chosen:
        chosen, report.stats_over = sorted(written), "all written motions"
    clips = (np.load(out / "new_joint_vecs" / f"{i}.npy", allow_pickle=False) for i in chosen)
    # grouped std: one value per feature block, as HumanML3D's released Std.npy holds
    Normalizer.fit(clips, groups=feature_groups(skeleton)).save(out)


def plan_units(cfg: BuildConfig) -> tuple[list[BuildUnit], int]:
    """The units to build and the number of captioned sequences absent from the AMASS folder."""
    if cfg.index:
        return units_from_index(cfg), 0
    return units_from_folder(cfg)


def _file_inputs(cfg: BuildConfig) -> dict[str, dict]:
    """The single-file inputs with their SHA-256 (per-sequence fingerprints are in .build/)."""
    files = {"index": cfg.index, "captions": cfg.captions}
    for gender in GENDERS:
        if _model_present(cfg.body_models, gender):
            files[f"body_model_{gender}"] = str(body_model_path(cfg.body_models, gender))
    return {name: {"path": str(Path(p).resolve()), "sha256": sha256_file(Path(p))} for name, p in files.items() if p}


def write_manifest(cfg: BuildConfig, report: BuildReport, out: Path) -> None:
    """manifest.json: what produced the folder, from which inputs, the counts and the config."""
    manifest = {
        "producer": "data_pipelines.build_humanml3d",
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "config": asdict(cfg),
        "inputs": _file_inputs(cfg),
        "counts": report.totals(),
        "stats_over": report.stats_over,
    }
    partial = out / f".{MANIFEST}.partial"
    partial.write_text(json.dumps(manifest, indent=1), encoding="utf-8")
    os.replace(partial, out / MANIFEST)


def build(cfg: BuildConfig) -> BuildReport:
    """Run the whole build; returns the report (also written as build_report.json / .md)."""
    _check_inputs(cfg)
    out = Path(cfg.out)
    with BuildLock(out, BuildInputError):
        out.mkdir(parents=True, exist_ok=True)
        (out / MANIFEST).unlink(missing_ok=True)  # the folder is no finished build until the end
        return _build(cfg, out)


def _build(cfg: BuildConfig, out: Path) -> BuildReport:
    units, unmatched = plan_units(cfg)
    settings = UnitSettings(
        out=str(out), body_models=cfg.body_models, fps=cfg.fps, head_trims=bool(cfg.index), mirror=cfg.mirror
    )
    report = BuildReport(mode="index" if cfg.index else "subset", mirror=cfg.mirror, unmatched_captions=unmatched)
    for result in progress(
        run_units(units, settings, cfg.workers), total=len(units), desc="AMASS rebuild", unit="files", leave=False
    ):
        report.add(result)
    splits = copy_splits(_split_folder(cfg), out)
    written = set(report.written_ids())
    report.missing_split_ids = {name: sum(1 for i in ids if i not in written) for name, ids in splits.items()}
    if report.written:
        _write_stats(out, splits, report)
    report.checks = check_outputs(
        out, report.subdataset_of_ids(), cfg.min_frames, cfg.max_frames, cfg.bone_std_tolerance
    )
    write_report(report, out)
    write_manifest(cfg, report, out)
    return report
