"""What a bundle folder holds and how its description (`bundle.json`) and its `manifest.json`
are written, read and checked.

Layout of a bundle folder:
  bundle.json      format version, skeleton, fps, sizes, the VQ and LM configs, served tasks
  vq.safetensors   the motion tokenizer's state_dict (codebook and EMA buffers included)
  lm/              transformers `save_pretrained` of the T5 model + the MotionVocab files
  stats.npz        feature mean / std (mgpt.motion.Normalizer) the tokenizer was trained with
  manifest.json    producer, sources (with hashes) and the sha256 of every file above

Only JSON, safetensors, npz (allow_pickle=False) and the tokenizer's own files are read: loading
a bundle executes no code from it.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, fields
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from mgpt.bundle.errors import BundleError, RequestError
from mgpt.hashing import file_hashes, folder_digest, sha256_file
from mgpt.lm.config import (
    FRAMES_PER_CODE,
    CompletionConfig,
    DecodingConfig,
    DecodingMode,
    LMConfig,
    SpanCorruptionConfig,
    TaskDecoding,
)
from mgpt.motion.skeleton import HUMANML3D, get_skeleton
from mgpt.vq.config import VQConfig, as_vq_config

# 2: the LM config names its preset family (t5-* / flan-t5-*) and decodes per task.
BUNDLE_FORMAT_VERSION = 2
BUNDLE_FILE = "bundle.json"
VQ_FILE = "vq.safetensors"
LM_DIR = "lm"
STATS_FILE = "stats.npz"
MANIFEST_FILE = "manifest.json"
BUNDLE_KIND = "mgpt-bundle"


@dataclass
class BundleSpec:
    """The description of a bundle (the content of bundle.json)."""

    skeleton: str = HUMANML3D.name
    fps: float = HUMANML3D.fps
    feature_dim: int = HUMANML3D.feature_dim
    frames_per_code: int = FRAMES_PER_CODE
    codebook_size: int = 512
    # Longest motion (frames) the model is asked to produce or read (196 = 9.8 s at 20 fps).
    max_frames: int = HUMANML3D.max_frames
    # Tasks the language model was trained on (names of mgpt.lm.templates).
    tasks: list[str] = field(default_factory=list)
    # Training stage of the language model: pretrain | instruct (None when unknown).
    stage: str | None = None
    vq: VQConfig = field(default_factory=VQConfig)
    lm: LMConfig = field(default_factory=LMConfig)
    format_version: int = BUNDLE_FORMAT_VERSION

    @property
    def max_seconds(self) -> float:
        return self.max_frames / self.fps

    @property
    def min_seconds(self) -> float:
        """One motion code: the shortest motion the tokenizer can produce."""
        return self.frames_per_code / self.fps

    def frames_for(self, seconds: Any, what: str = "seconds") -> int:
        """Seconds -> frames at `fps`; RequestError outside [one code, max_seconds] or not a number."""
        try:
            value = float(seconds)
        except (TypeError, ValueError):
            raise RequestError(f"{what} must be a number of seconds, got {seconds!r}") from None
        if not math.isfinite(value) or value <= 0:
            raise RequestError(f"{what} must be a positive number of seconds, got {seconds!r}")
        if value > self.max_seconds + 1e-9:
            raise RequestError(
                f"{what}={value:g} is longer than the longest motion this model makes: "
                f"{self.max_seconds:g} s ({self.max_frames} frames at {self.fps:g} fps)"
            )
        frames = round(value * self.fps)
        if frames < self.frames_per_code:
            raise RequestError(f"{what}={value:g} is shorter than one motion code ({self.min_seconds:g} s)")
        return frames

    def check(self) -> None:
        """Raise BundleError when the sizes recorded in different places disagree."""
        try:
            skel = get_skeleton(self.skeleton)
        except KeyError as err:
            raise BundleError(f"bundle skeleton {self.skeleton!r} is unknown: {err}") from None
        pairs = [
            ("feature_dim", self.feature_dim, "skeleton feature size", skel.feature_dim),
            ("feature_dim", self.feature_dim, "vq.feature_dim", self.vq.feature_dim),
            ("codebook_size", self.codebook_size, "vq.codebook_size", self.vq.codebook_size),
            ("frames_per_code", self.frames_per_code, "vq frames per code", self.vq.frames_per_code),
            ("frames_per_code", self.frames_per_code, "lm.frames_per_code", self.lm.frames_per_code),
        ]
        for name, value, other_name, other in pairs:
            if value != other:
                raise BundleError(f"bundle {name}={value} disagrees with {other_name}={other}")
        if abs(self.fps - self.lm.fps) > 1e-6:
            raise BundleError(f"bundle fps={self.fps} disagrees with lm.fps={self.lm.fps}")
        if self.max_frames < self.frames_per_code:
            raise BundleError(f"max_frames={self.max_frames} is shorter than one motion code")

    def to_dict(self) -> dict[str, Any]:
        return {"kind": BUNDLE_KIND, **asdict(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = BUNDLE_FILE) -> BundleSpec:
        if data.get("kind") != BUNDLE_KIND:
            raise BundleError(f"{where} is not an mgpt bundle description (kind={data.get('kind')!r})")
        version = data.get("format_version")
        if version != BUNDLE_FORMAT_VERSION:
            raise BundleError(
                f"{where} has format_version {version}; this mgpt reads version {BUNDLE_FORMAT_VERSION} "
                "(export the checkpoint again with this version of mgpt)"
            )
        values = {k: v for k, v in data.items() if k != "kind"}
        _refuse_unknown(values, {f.name for f in fields(cls)}, where)
        try:
            values["vq"] = as_vq_config(values.get("vq", {}))
            values["lm"] = lm_config_from_dict(values.get("lm", {}), where)
            spec = cls(**values)
        except (TypeError, ValueError) as err:
            raise BundleError(f"{where}: {err}") from None
        spec.check()
        return spec

    def save(self, folder: Path) -> Path:
        path = Path(folder) / BUNDLE_FILE
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        return path

    @classmethod
    def load(cls, folder: Path) -> BundleSpec:
        path = Path(folder) / BUNDLE_FILE
        return cls.from_dict(read_json(path), str(path))


def _refuse_unknown(values: dict[str, Any], known: set[str], where: str) -> None:
    unknown = sorted(set(values) - known)
    if unknown:
        raise BundleError(f"{where}: unknown fields {unknown}")


def _values(kind: type, data: Any, where: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise BundleError(f"{where} must be a mapping, got {data!r}")
    _refuse_unknown(data, {f.name for f in fields(kind)}, where)
    return dict(data)


def _task_decoding(data: Any, where: str) -> TaskDecoding:
    values = _values(TaskDecoding, data, where)
    if "mode" in values:
        values["mode"] = DecodingMode(values["mode"])
    return TaskDecoding(**values)


def _decoding_config(data: Any, where: str) -> DecodingConfig:
    values = _values(DecodingConfig, data or {}, where)
    tasks = values.get("tasks") or {}
    if not isinstance(tasks, dict):
        raise BundleError(f"{where} tasks must map task names to decoding settings")
    values["tasks"] = {task: _task_decoding(v, f"{where} tasks.{task}") for task, v in tasks.items()}
    if values.get("mode") is not None:
        values["mode"] = DecodingMode(values["mode"])
    return DecodingConfig(**values)


def lm_config_from_dict(data: dict[str, Any], where: str = "lm config") -> LMConfig:
    """An LMConfig from plain nested dicts (bundle.json or a checkpoint's config.yaml)."""
    values = _values(LMConfig, data, where)
    values["span_corruption"] = SpanCorruptionConfig(
        **_values(SpanCorruptionConfig, values.get("span_corruption") or {}, f"{where} (span_corruption)")
    )
    values["completion"] = CompletionConfig(
        **_values(CompletionConfig, values.get("completion") or {}, f"{where} (completion)")
    )
    values["decoding"] = _decoding_config(values.get("decoding"), f"{where} (decoding)")
    return LMConfig(**values)


def read_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise BundleError(f"{path} is missing")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise BundleError(f"cannot read {path}: {err}") from None
    if not isinstance(data, dict):
        raise BundleError(f"{path} must hold a JSON object")
    return data


def write_manifest(folder: Path, producer: str, sources: list[dict[str, Any]]) -> Path:
    """manifest.json: who made the bundle, from what, and the sha256 of each of its files."""
    folder = Path(folder)
    files = file_hashes(folder, skip=frozenset({MANIFEST_FILE}))
    manifest = {
        "kind": "mgpt-bundle-manifest",
        "format_version": BUNDLE_FORMAT_VERSION,
        "producer": producer,
        "mgpt_version": _mgpt_version(),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "sources": sources,
        "files": files,
        "digest": folder_digest(files),
    }
    path = folder / MANIFEST_FILE
    path.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return path


def _mgpt_version() -> str:
    try:
        return version("mgpt")
    except PackageNotFoundError:
        return "unknown"


def verify_manifest(folder: Path) -> dict[str, Any]:
    """Check that every file the manifest lists is present and unchanged; return the manifest."""
    folder = Path(folder)
    manifest = read_json(folder / MANIFEST_FILE)
    listed = manifest.get("files")
    if not isinstance(listed, dict) or not listed:
        raise BundleError(f"{folder / MANIFEST_FILE} lists no files")
    for rel, expected in sorted(listed.items()):
        path = folder / rel
        if not path.is_file():
            raise BundleError(f"bundle file {rel} listed in {MANIFEST_FILE} is missing from {folder}")
        if sha256_file(path) != expected:
            raise BundleError(f"bundle file {rel} does not match its sha256 in {MANIFEST_FILE} (corrupted or edited)")
    return manifest
