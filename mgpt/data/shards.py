"""Write motion shards: validated MotionRecords -> webdataset tar shards per split + manifest.

Layout of the output folder::

    <out>/manifest.json            what made it, counts, shard list with sha256, size and sample counts
    <out>/Mean.npy  <out>/Std.npy  normalisation statistics over the train split (float32, (D,))
    <out>/<extra files>            optional, written by the `extras` hook and listed in the manifest
    <out>/quarantine.jsonl         one line per rejected input: {id, reason, source, detail, split};
                                   malformed caption lines of kept motions too ("scope": "caption")
    <out>/<split>/shard-000000.tar            samples as in mgpt/data/schema.py
    <out>/<split>/shard-000000.index.json     member offsets and each sample's SHA-256, for random access (map-style view)

The build is locked, staged beside <out> and moved into place when complete (mgpt/data/build_output.py):
two builds of one folder never mix, and a killed build leaves the old set or none. Counts add up:
per split, read = written + quarantined motions; dropped captions (empty text, sub-clip too short,
malformed line) are counted apart in `captions_dropped`.

Shard-count rule (ShardRule). A run reads a split with R ranks x W loader workers = R*W slots; the
loader hands whole shards to slots, so the shard count should be a multiple of R*W and shards
should be equal in size. For a split of n samples:

* big split (n >= base * min_samples_per_shard, base = world_size * workers_per_rank, 64*4 = 256
  by default): base * ceil(n / (base * max_samples_per_shard)) shards, a multiple of base;
* small split: the largest power of two p with p * min_samples_per_shard <= n (at least 1). A power
  of two divides, or is divided by, every power-of-two slot count, so the loader can split the
  shards (or the samples of a shard) evenly.

Samples are sorted by key, permuted with a generator seeded by (seed, split) and cut into
contiguous runs whose sizes differ by at most 1. ``shards_per_split`` overrides the rule. The same
input and seed give byte-identical tar files (see mgpt/data/tario.py for the fixed header fields).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import shutil
import zlib
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mgpt.data.build_output import StagedOutput
from mgpt.data.records import REJECT_REASONS, MotionRecord, Rejected
from mgpt.data.schema import SCHEMA_VERSION, MotionMeta, decode_npy, encode_json, encode_npy, shard_key
from mgpt.data.shard_checks import CheckedRecord, CheckLimits, check_record, feature_dim_of, mirror_id, mirrored
from mgpt.data.tario import index_samples, write_tar
from mgpt.hashing import sha256_file
from mgpt.motion.normalizer import Normalizer, feature_groups
from mgpt.motion.skeleton import HUMANML3D
from mgpt.progress import progress

MANIFEST = "manifest.json"
QUARANTINE = "quarantine.jsonl"
MEAN_FILE, STD_FILE = "Mean.npy", "Std.npy"
_SPLIT_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


class ShardBuildError(RuntimeError):
    """The shard set cannot be built (bad options, unusable input); the message says why."""


class TooManyBadInputs(ShardBuildError):
    """More inputs were rejected than max_bad_fraction allows."""


@dataclass
class ShardRule:
    world_size: int = 64
    workers_per_rank: int = 4
    min_samples_per_shard: int = 16
    max_samples_per_shard: int = 2000

    def num_shards(self, num_samples: int) -> int:
        if num_samples <= 0:
            return 0
        base = self.world_size * self.workers_per_rank
        if num_samples >= base * self.min_samples_per_shard:
            return base * math.ceil(num_samples / (base * self.max_samples_per_shard))
        fit = max(1, num_samples // self.min_samples_per_shard)
        return 1 << (fit.bit_length() - 1)


@dataclass
class ShardBuildOptions:
    seed: int = 0
    min_frames: int = HUMANML3D.min_frames
    max_frames: int = HUMANML3D.max_kept_frames
    require_captions: bool = False
    mirror: bool = False  # add M<id> copies for motions whose mirror the source lacks
    max_bad_fraction: float = 0.05
    shards_per_split: int | None = None  # overrides the rule
    rule: ShardRule = field(default_factory=ShardRule)
    default_split: str = "train"  # for records whose source gives no split
    stats_split: str = "train"
    # Pool the std inside each feature group (root, ric, rotations, velocities, contacts) the way
    # HumanML3D's Mean/Std were made; off = plain per-dimension std.
    pool_std_groups: bool = True
    overwrite: bool = False


@dataclass
class _Staged:
    key: str
    meta: MotionMeta
    offset: int  # into the split's staging file: features.npy bytes then captions.json bytes
    sizes: tuple[int, int]


class _Staging:
    """Encoded samples spilled to disk per split, so memory holds only small metadata."""

    def __init__(self, root: Path) -> None:
        self.root = root
        root.mkdir(parents=True)
        self.files: dict[str, Any] = {}
        self.entries: dict[str, list[_Staged]] = defaultdict(list)

    def add(self, split: str, checked: CheckedRecord) -> _Staged:
        rec = checked.record
        feats = encode_npy(checked.features)
        caps = encode_json([c.to_dict() for c in checked.captions])
        f = self.files.get(split)
        if f is None:
            f = self.files[split] = open(self.root / f"{split}.bin", "w+b")  # noqa: SIM115 - one open file per split until close()
        offset = f.seek(0, 2)
        f.write(feats)
        f.write(caps)
        frames = rec.meta.get("clip_frames") if "parent" in rec.meta else None
        meta = MotionMeta(
            id=rec.id,
            source=rec.source,
            fps=float(rec.fps),
            skeleton=rec.skeleton,
            num_frames=int(checked.features.shape[0]),
            split=split,
            mirror_of=rec.meta.get("mirror_of"),
            parent=rec.meta.get("parent"),
            clip_frames=None if frames is None else [int(f) for f in frames],
            origin=rec.meta.get("origin"),
        )
        entry = _Staged(shard_key(rec.id), meta, offset, (len(feats), len(caps)))
        self.entries[split].append(entry)
        return entry

    def features(self, split: str, entry: _Staged) -> np.ndarray:
        f = self.files[split]
        f.seek(entry.offset)
        return decode_npy(f.read(entry.sizes[0]))

    def drop(self, split: str, dropped: set[int]) -> None:
        """Forget the entries with these id()s (their bytes stay in the staging file, unused)."""
        self.entries[split] = [e for e in self.entries[split] if id(e) not in dropped]

    def members(self, split: str, entry: _Staged) -> dict[str, Any]:
        f = self.files[split]
        f.seek(entry.offset)
        blob = f.read(sum(entry.sizes))
        n_feat = entry.sizes[0]
        return {
            "__key__": entry.key,
            "features.npy": blob[:n_feat],
            "captions.json": blob[n_feat:],
            "meta.json": encode_json(asdict(entry.meta)),
        }

    def close(self) -> None:
        for f in self.files.values():
            f.close()
        shutil.rmtree(self.root, ignore_errors=True)


def _new_counts() -> dict[str, Any]:
    return {"read": 0, "written": 0, "quarantined": dict.fromkeys(REJECT_REASONS, 0), "mirrors_added": 0}


def _caption_problems(record: MotionRecord, split: str, dropped: Counter, seen: set[tuple[str, str]]) -> list[dict]:
    """Quarantine entries for the malformed caption lines the reader left out of a kept record
    (once per caption file: sub-clip records share their parent's)."""
    entries = []
    for line in record.meta.get("bad_caption_lines", []):
        where = (str(record.meta.get("path", record.id)), line)
        if where in seen:
            continue
        seen.add(where)
        dropped["malformed_caption_line"] += 1
        entries.append(
            {
                "id": record.id,
                "reason": "malformed_caption_line",
                "source": record.source,
                "detail": line,
                "split": split,
                "scope": "caption",
            }
        )
    return entries


def build_motion_shards(
    items: Iterable[MotionRecord | Rejected],
    out: str | Path,
    options: ShardBuildOptions | None = None,
    source: dict[str, Any] | Callable[[], dict[str, Any]] | None = None,
    command: list[str] | None = None,
    extras: Callable[[Path, dict[str, Any]], list[str]] | None = None,
) -> dict[str, Any]:
    """Validate, stage and write every item; returns the manifest (also written to <out>).

    `source` describes the inputs; a callable is asked once every item is read (what a split
    rule did, for one, is only known then).

    `extras(folder, splits)` may write more files into the folder once the shards are written
    (what a later stage would otherwise work out from every sample at each start; `splits` is
    the manifest's); it returns their names, which the manifest lists under "extras" with their
    size and SHA-256, so they are checked like the shards."""
    opts = options or ShardBuildOptions()
    with StagedOutput(out, opts.overwrite, ShardBuildError, "shard set", leftovers=frozenset({QUARANTINE})) as output:
        manifest = _build(items, output, opts)
        if extras is not None:
            names = extras(output.staging, manifest["splits"])
            manifest["extras"] = {name: extra_entry(output.staging, name) for name in names}
        manifest.update(source=(source() if callable(source) else source) or {}, command=command or [])
        (output.staging / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        output.commit()
    return manifest


def _build(items: Iterable[MotionRecord | Rejected], output: StagedOutput, opts: ShardBuildOptions) -> dict[str, Any]:
    root = output.staging
    limits = CheckLimits(opts.min_frames, opts.max_frames, opts.require_captions)
    counts: dict[str, dict[str, Any]] = defaultdict(_new_counts)
    quarantine: list[dict[str, Any]] = []
    dropped: Counter = Counter()
    bad_lines_seen: set[tuple[str, str]] = set()
    staging = _Staging(root / ".spill")
    skeleton: str | None = None
    seen: set[str] = set()
    # Mirrors are staged at once (memory holds no features) and dropped at the end when the
    # source turns out to hold that mirror itself, or the record is itself a mirror.
    mirrors: list[tuple[str, str, _Staged, str | None]] = []
    by_origin: dict[str, dict[str, Any]] = defaultdict(_new_counts)
    windows = {"parents": set(), "samples": 0, "remainder_frames_dropped": 0}
    try:
        for item in progress(items, desc="build_motion_shards: read", unit="motions", leave=False):
            split = getattr(item, "split", None) or opts.default_split
            if not _SPLIT_NAME.match(split):
                raise ShardBuildError(f"split name {split!r} of {item.id!r} is not a plain folder name")
            counts[split]["read"] += 1
            origin = _origin_of(item)
            if origin is not None:
                by_origin[origin]["read"] += 1
            if isinstance(item, MotionRecord):
                if item.meta.get("window"):
                    windows["parents"].add(item.meta["parent"])
                    windows["samples"] += 1
                    windows["remainder_frames_dropped"] += int(item.meta.get("remainder_frames_dropped", 0))
                skeleton = skeleton or item.skeleton
                result = check_record(item, limits, skeleton, dropped)
                key = shard_key(item.id)
                if not isinstance(result, Rejected) and key in seen:
                    result = Rejected(item.id, "duplicate_id", item.source, f"key {key!r} was already written")
            else:
                result = item
            if isinstance(result, Rejected):
                counts[split]["quarantined"][result.reason] += 1
                if origin is not None:
                    by_origin[origin]["quarantined"][result.reason] += 1
                quarantine.append({**result.to_dict(), "split": split, **({"origin": origin} if origin else {})})
                continue
            quarantine += _caption_problems(item, split, dropped, bad_lines_seen)
            seen.add(key)
            staging.add(split, result)
            counts[split]["written"] += 1
            if origin is not None:
                by_origin[origin]["written"] += 1
            if opts.mirror and not item.meta.get("mirror_of"):
                mirrors.append((split, item.id, staging.add(split, mirrored(result)), origin))
        _check_bad_fraction(counts, opts.max_bad_fraction, output, quarantine)
        unwanted: dict[str, set[int]] = defaultdict(set)
        for split, rid, entry, origin in mirrors:
            is_mirror_itself = rid.startswith("M") and shard_key(rid[1:]) in seen
            if is_mirror_itself or shard_key(mirror_id(rid)) in seen:
                unwanted[split].add(id(entry))
            else:
                counts[split]["mirrors_added"] += 1
                if origin is not None:
                    by_origin[origin]["mirrors_added"] += 1
        for split, ids in unwanted.items():
            staging.drop(split, ids)
        _resolve_mirror_of(staging)
        splits = {split: _write_split(root, split, staging, opts) for split in sorted(staging.entries)}
        stats = _write_stats(root, staging, opts.stats_split, skeleton, opts.pool_std_groups)
    except ShardBuildError:
        _write_quarantine(output.report_path(QUARANTINE), quarantine)
        raise
    finally:
        staging.close()
    _write_quarantine(root / QUARANTINE, quarantine)
    options = asdict(opts)
    options.pop("overwrite")  # how the folder was replaced, not what it holds
    return {
        "kind": "motion_shards",
        "schema_version": SCHEMA_VERSION,
        "options": options,
        "skeleton": skeleton,
        "feature_dim": stats["feature_dim"],
        "fps": _common_fps(staging),
        "stats": stats,
        "counts": {
            "splits": dict(sorted(counts.items())),
            "total": _total(counts.values()),
            **({"sources": dict(sorted(by_origin.items()))} if by_origin else {}),
        },
        "windows": {
            "parents": len(windows["parents"]),
            "samples": windows["samples"],
            "remainder_frames_dropped": windows["remainder_frames_dropped"],
        },
        "captions_dropped": dict(sorted(dropped.items())),
        "quarantine": QUARANTINE,
        "splits": splits,
    }


def _origin_of(item: MotionRecord | Rejected) -> str | None:
    """The source name of an item of a build from several sources (None for a single source)."""
    return item.meta.get("origin") if isinstance(item, MotionRecord) else item.origin


def _total(per_split: Iterable[dict[str, Any]]) -> dict[str, Any]:
    total = _new_counts()
    for c in per_split:
        for name in ("read", "written", "mirrors_added"):
            total[name] += c[name]
        for reason, n in c["quarantined"].items():
            total["quarantined"][reason] += n
    return total


def _check_bad_fraction(
    counts: dict[str, dict[str, Any]], limit: float, output: StagedOutput, quarantine: list
) -> None:
    total = _total(counts.values())
    if total["read"] == 0:
        raise ShardBuildError("the source yielded no inputs at all")
    bad = sum(total["quarantined"].values())
    reasons = ", ".join(f"{r}={n}" for r, n in total["quarantined"].items() if n)
    if bad > limit * total["read"]:
        raise TooManyBadInputs(
            f"{bad} of {total['read']} inputs ({bad / total['read']:.1%}) were rejected, more than "
            f"max_bad_fraction={limit:.1%} ({reasons}); see {output.report_path(QUARANTINE)}. No shards were written."
        )
    if total["written"] == 0:
        raise ShardBuildError(
            f"none of the {total['read']} inputs passed the checks ({reasons}): there is nothing "
            f"to write; see {output.report_path(QUARANTINE)}"
        )


def _resolve_mirror_of(staging: _Staging) -> None:
    """A source record named M<id> next to <id> is that motion's mirror, unless the source said."""
    for entries in staging.entries.values():
        ids = {e.meta.id for e in entries}
        for e in entries:
            if e.meta.mirror_of is None and e.meta.id.startswith("M") and e.meta.id[1:] in ids:
                e.meta.mirror_of = e.meta.id[1:]


def _write_split(out: Path, split: str, staging: _Staging, opts: ShardBuildOptions) -> dict[str, Any]:
    entries = sorted(staging.entries[split], key=lambda e: e.key)
    rng = np.random.default_rng([opts.seed, zlib.crc32(split.encode())])
    order = [entries[i] for i in rng.permutation(len(entries))]
    n_shards = min(opts.shards_per_split or opts.rule.num_shards(len(order)), len(order))
    (out / split).mkdir(exist_ok=True)
    shards = []
    for s in range(n_shards):
        chunk = order[s * len(order) // n_shards : (s + 1) * len(order) // n_shards]
        rel = f"{split}/shard-{s:06d}.tar"
        write_tar(out / rel, (staging.members(split, e) for e in chunk))
        shards.append({"path": rel, "samples": len(chunk), **file_entry(out, rel)})
    return {"samples": len(order), "shards": shards}


def extra_entry(root: Path, name: str) -> dict[str, Any]:
    """The manifest's entry for an extra file at the set's root: its size and SHA-256."""
    return {"bytes": (root / name).stat().st_size, "sha256": sha256_file(root / name)}


def file_entry(root: Path, rel: str) -> dict[str, Any]:
    """A written shard's manifest fields besides its sample count: its size and SHA-256, and
    those of the random-access index written next to it here (which holds each sample's SHA-256)."""
    index_rel = rel[: -len(".tar")] + ".index.json"
    index_bytes = json.dumps(index_samples(root / rel, digests=True), separators=(",", ":")).encode()
    (root / index_rel).write_bytes(index_bytes)
    return {
        "sha256": sha256_file(root / rel),
        "bytes": (root / rel).stat().st_size,
        "index": index_rel,
        "index_sha256": hashlib.sha256(index_bytes).hexdigest(),
        "index_bytes": len(index_bytes),
    }


def _write_stats(
    out: Path, staging: _Staging, stats_split: str, skeleton: str | None, pool_groups: bool
) -> dict[str, Any]:
    """Mean.npy / Std.npy over the stats split (every split when it is empty), via Normalizer.fit."""
    use = stats_split if staging.entries.get(stats_split) else None
    splits = [use] if use else sorted(staging.entries)
    frames = sum(e.meta.num_frames for split in splits for e in staging.entries[split])
    clips = (staging.features(split, e) for split in splits for e in staging.entries[split])
    groups = feature_groups(skeleton) if pool_groups and skeleton and feature_dim_of(skeleton) is not None else None
    normalizer = Normalizer.fit(clips, groups=groups)
    normalizer.save(out)
    return {
        "mean": MEAN_FILE,
        "std": STD_FILE,
        "split": use or "all",
        "frames": frames,
        "feature_dim": normalizer.dim,
        "pooled_std_groups": groups is not None,
        "sha256": {name: sha256_file(out / name) for name in (MEAN_FILE, STD_FILE)},
    }


def _common_fps(staging: _Staging) -> float | list[float]:
    values = sorted({e.meta.fps for entries in staging.entries.values() for e in entries})
    return values[0] if len(values) == 1 else values


def _write_quarantine(path: Path, quarantine: list[dict[str, Any]]) -> None:
    with open(path, "w", encoding="utf-8") as f:
        for entry in quarantine:
            f.write(json.dumps(entry, sort_keys=True, ensure_ascii=False) + "\n")
