"""Turn input files into HumanML3D-layout outputs, one process per file, resumably.

A `BuildUnit` is one input file and the clips cut from it, so the body model runs once per
file. Each finished unit leaves a sidecar `<out>/.build/<key>.json` with the SHA-256 of every
file it wrote and the fingerprint of its input and settings; a later run skips a unit whose
sidecar matches and whose outputs still hash the same, and redoes it otherwise (a corrupted or
deleted output, a changed input or setting).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mgpt.data.records import Rejected
from mgpt.hashing import sha256_file
from mgpt.motion import features_to_joints, joints_to_features
from mgpt.motion.errors import MotionError

from .body_model import BodyModelBank
from .conventions import HUMANACT12, cut_frames, humanml3d_clip, mirror_joints, negate_x
from .index import mirror_text_line
from .reader import NUM_BODY_JOINTS, SOURCE_NAME, TARGET_FPS, AmassSequence, read_amass_file

SIDECAR_DIR = ".build"
SIDECAR_VERSION = 1
MIN_CLIP_FRAMES = 2  # features need two frames (velocities)


@dataclass
class ClipSpec:
    """One output motion: frames [start:end] (end -1 = to the end) of the unit's sequence."""

    motion_id: str
    start_frame: int = 0
    end_frame: int = -1
    text_lines: list[str] | None = None  # caption lines to write to texts/<id>.txt
    mirror_text_lines: list[str] | None = None  # for M<id>; derived from text_lines when None


@dataclass
class BuildUnit:
    key: str  # unique, file-name safe
    source: str  # path as the user listed it (for reports)
    subdataset: str
    input_path: str | None  # None = the listed file does not exist
    kind: str = "amass"  # "amass" or "humanact12" (a (T, >=22, 3) joint array at 20 fps)
    clips: list[ClipSpec] = field(default_factory=list)


@dataclass
class UnitSettings:
    out: str
    body_models: str
    fps: int = TARGET_FPS
    head_trims: bool = True  # HumanML3D's per-sub-dataset head trims
    mirror: bool = True
    skeleton: str = "humanml3d"

    def fingerprint(self) -> str:
        keep = {k: v for k, v in asdict(self).items() if k not in ("out", "body_models")}
        return hashlib.sha256(json.dumps(keep, sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class UnitResult:
    key: str
    subdataset: str
    clips_read: int
    written: list[dict] = field(default_factory=list)  # {"id", "frames", "mirrored"}
    rejected: list[dict] = field(default_factory=list)  # Rejected.to_dict()
    missing_text: list[str] = field(default_factory=list)
    resumed: bool = False


def unit_key(rel: str) -> str:
    """A file-name-safe, run-stable key for an input path (its sidecar's name)."""
    readable = re.sub(r"[^A-Za-z0-9_.-]+", "__", rel)[-80:]
    return f"{readable}-{hashlib.sha1(rel.encode()).hexdigest()[:10]}"


def _input_fingerprint(unit: BuildUnit) -> dict:
    clips = hashlib.sha256(json.dumps([asdict(c) for c in unit.clips], sort_keys=True).encode()).hexdigest()[:16]
    info = {"clips": clips, "kind": unit.kind}
    if unit.input_path is not None:
        stat = os.stat(unit.input_path)
        info.update(size=stat.st_size, mtime_ns=stat.st_mtime_ns)
    return info


def _atomic_write(path: Path, write: Callable[[Path], None]) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    write(tmp)
    os.replace(tmp, path)
    return sha256_file(path)


def _save_npy(path: Path, array: np.ndarray) -> str:
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as handle:
            np.save(handle, array)

    return _atomic_write(path, write)


def _save_text(path: Path, lines: list[str]) -> str:
    return _atomic_write(path, lambda tmp: tmp.write_text("".join(f"{line}\n" for line in lines), encoding="utf-8"))


def sidecar_path(out: str | Path, key: str) -> Path:
    return Path(out) / SIDECAR_DIR / f"{key}.json"


def _valid_sidecar(unit: BuildUnit, settings: UnitSettings) -> UnitResult | None:
    """The recorded result when the unit's sidecar matches and all its outputs hash the same."""
    path = sidecar_path(settings.out, unit.key)
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if record.get("version") != SIDECAR_VERSION or record.get("settings") != settings.fingerprint():
        return None
    if record.get("input") != _input_fingerprint(unit):
        return None
    out = Path(settings.out)
    for rel, digest in record["outputs"].items():
        if not (out / rel).is_file() or sha256_file(out / rel) != digest:
            return None
    result = UnitResult(**record["result"])
    result.resumed = True
    return result


def _source_name(unit: BuildUnit) -> str:
    return HUMANACT12 if unit.kind == HUMANACT12 else SOURCE_NAME


def _load_sequence(unit: BuildUnit, bank: BodyModelBank, fps: int) -> AmassSequence | Rejected:
    if unit.kind == HUMANACT12:
        try:
            joints = np.load(unit.input_path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as err:
            return Rejected(unit.source, "unreadable", HUMANACT12, str(err))
        if joints.ndim != 3 or joints.shape[1] < NUM_BODY_JOINTS or joints.shape[2] != 3:
            return Rejected(unit.source, "bad_shape", HUMANACT12, f"joints {joints.shape}")
        joints = joints[:, :NUM_BODY_JOINTS].astype(np.float32)
        return AmassSequence(unit.source, joints, 20.0, 20.0, 1, "neutral")
    return read_amass_file(unit.input_path, bank, target_fps=fps)


def _clip_joints(seq: AmassSequence, unit: BuildUnit, clip: ClipSpec, settings: UnitSettings) -> np.ndarray:
    if settings.head_trims:
        return humanml3d_clip(seq.joints, unit.subdataset, clip.start_frame, clip.end_frame, settings.fps)
    joints = cut_frames(seq.joints, clip.start_frame, clip.end_frame)
    return joints if unit.kind == HUMANACT12 else negate_x(joints)


def _write_motion(out: Path, motion_id: str, joints: np.ndarray, skeleton: str, outputs: dict) -> int:
    features = np.asarray(joints_to_features(joints, skeleton=skeleton), dtype=np.float32)
    recovered = np.asarray(features_to_joints(features, skeleton=skeleton), dtype=np.float32)
    outputs[f"new_joint_vecs/{motion_id}.npy"] = _save_npy(out / "new_joint_vecs" / f"{motion_id}.npy", features)
    outputs[f"new_joints/{motion_id}.npy"] = _save_npy(out / "new_joints" / f"{motion_id}.npy", recovered)
    return int(features.shape[0])


def process_unit(unit: BuildUnit, settings: UnitSettings, bank: BodyModelBank | None = None) -> UnitResult:
    """Build every clip of one unit (or return the verified result of an earlier run)."""
    previous = _valid_sidecar(unit, settings)
    if previous is not None:
        return previous
    result = UnitResult(unit.key, unit.subdataset, clips_read=len(unit.clips))

    def reject_all(rejection: Rejected) -> UnitResult:
        for clip in unit.clips:
            result.rejected.append(
                Rejected(
                    clip.motion_id, rejection.reason, rejection.source, f"{unit.source}: {rejection.detail}"
                ).to_dict()
            )
        return result

    if unit.input_path is None:
        return reject_all(Rejected(unit.source, "missing_motion", _source_name(unit), "file not found"))
    seq = _load_sequence(unit, bank or BodyModelBank(settings.body_models), settings.fps)
    if isinstance(seq, Rejected):
        return reject_all(seq)
    out, outputs = Path(settings.out), {}
    for clip in unit.clips:
        joints = _clip_joints(seq, unit, clip, settings)
        if joints.shape[0] < MIN_CLIP_FRAMES:
            cut = f"[{clip.start_frame}:{clip.end_frame}] of {seq.joints.shape[0]} frames"
            detail = f"{unit.source}: {cut} leaves {joints.shape[0]}"
            result.rejected.append(Rejected(clip.motion_id, "too_short", _source_name(unit), detail).to_dict())
            continue
        try:
            frames = _write_motion(out, clip.motion_id, joints, settings.skeleton, outputs)
        except MotionError as err:  # a degenerate skeleton (e.g. zero-length bones) has no features
            detail = f"{unit.source}: {err}"
            result.rejected.append(Rejected(clip.motion_id, "bad_shape", _source_name(unit), detail).to_dict())
            continue
        if clip.text_lines is not None:
            outputs[f"texts/{clip.motion_id}.txt"] = _save_text(
                out / "texts" / f"{clip.motion_id}.txt", clip.text_lines
            )
        else:
            result.missing_text.append(clip.motion_id)
        if settings.mirror:
            mirror_id = f"M{clip.motion_id}"
            _write_motion(out, mirror_id, mirror_joints(joints), settings.skeleton, outputs)
            lines = clip.mirror_text_lines
            if lines is None and clip.text_lines is not None:
                lines = [mirror_text_line(line) for line in clip.text_lines]
            if lines is not None:
                outputs[f"texts/{mirror_id}.txt"] = _save_text(out / "texts" / f"{mirror_id}.txt", lines)
        result.written.append({"id": clip.motion_id, "frames": frames, "mirrored": settings.mirror})
    record = {
        "version": SIDECAR_VERSION,
        "unit": unit.source,
        "settings": settings.fingerprint(),
        "input": _input_fingerprint(unit),
        "outputs": outputs,
        "result": asdict(result),
    }
    _atomic_write(sidecar_path(out, unit.key), lambda tmp: tmp.write_text(json.dumps(record), encoding="utf-8"))
    return result


_WORKER_BANK: BodyModelBank | None = None


def _worker_init(body_models: str) -> None:
    global _WORKER_BANK
    _WORKER_BANK = BodyModelBank(body_models)


def _worker_run(unit: BuildUnit, settings: UnitSettings) -> UnitResult:
    return process_unit(unit, settings, _WORKER_BANK)


def run_units(units: Iterable[BuildUnit], settings: UnitSettings, workers: int = 1) -> Iterator[UnitResult]:
    """Process units in order (workers <= 1) or over a process pool; yields results as they finish."""
    units = list(units)
    if workers <= 1:
        bank = BodyModelBank(settings.body_models)
        for unit in units:
            yield process_unit(unit, settings, bank)
        return
    with ProcessPoolExecutor(max_workers=workers, initializer=_worker_init, initargs=(settings.body_models,)) as pool:
        # chunks keep the per-task overhead low for the many small files of AMASS
        yield from pool.map(_worker_run, units, [settings] * len(units), chunksize=max(1, len(units) // (workers * 8)))
