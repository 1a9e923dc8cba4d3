"""Checks that a shard folder is what its manifest.json says, wherever a shard set is read.

- On open (`read_shard_manifest`): the manifest is a JSON object of the expected kind and schema
  version, every shard entry is well formed, and every listed shard, index and extra file (files
  a later stage reads, written by the builder's `extras` hook) exists with the size the manifest
  records. Missing or resized files are all named at once, before any work.
- On first read (`verify_once`): a shard's (and its index's) SHA-256 is compared with the
  manifest, once per file per process. Readers hash bytes they hold anyway (the memory-mapped
  shard, the index text), so the check costs one pass over data already in the page cache.
- Per sample (`verify_sample`), for the random-access reader: the index (itself checked against
  the manifest) records each sample's SHA-256, and a sample's bytes are compared with it when
  they are read, before they are decoded. Nothing is hashed up front, so the first batch does not
  wait for the whole set to be hashed, and a damaged sample is still refused before it is used.
- The sample count of every shard is compared with the manifest by every reader, indexed or not.
- `verify_shard_set`: all of the above for every file, hashed afresh (`mgpt verify`,
  `python -m data_pipelines.verify`).
"""

from __future__ import annotations

import hashlib
import json
import mmap
import os
import time
from pathlib import Path
from typing import Any

from mgpt.data.collector import collector_paused
from mgpt.data.schema import SCHEMA_VERSION
from mgpt.hashing import sha256_file

MANIFEST = "manifest.json"
SHARD_KINDS = ("motion_shards", "token_shards", "pair_shards")
_SHOWN = 5

# (file, sha256) pairs this process has verified; forked loader workers inherit it.
_VERIFIED: set[tuple[str, str]] = set()


class ShardSetError(ValueError):
    """A shard folder that is missing, has no usable manifest, was written with another schema
    version, or whose files differ from what the manifest records."""


def _listing(items: list[str]) -> str:
    more = f" and {len(items) - _SHOWN} more" if len(items) > _SHOWN else ""
    return ", ".join(items[:_SHOWN]) + more


def read_manifest_file(path: Path, error: type[ValueError] = ShardSetError) -> dict[str, Any]:
    """A manifest.json as a dict, or one clear error (missing, not UTF-8, truncated, not an object)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{path} is missing") from None
    except (OSError, UnicodeDecodeError) as err:
        raise error(f"cannot read {path}: {err}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise error(f"{path} is not valid JSON (truncated or damaged?): {err}") from None
    if not isinstance(data, dict):
        raise error(f"{path} does not hold a JSON object (found {type(data).__name__})")
    return data


def _inside(rel: Any) -> bool:
    """A relative path that stays inside the set's folder (string tests: a set lists thousands of
    entries, and a PurePosixPath for each cost 20 ms on a 10,000-motion token set's open)."""
    return isinstance(rel, str) and bool(rel) and not rel.startswith("/") and ".." not in rel.split("/")


def check_entries(root: Path, manifest: dict[str, Any], error: type[ValueError]) -> None:
    splits = manifest.get("splits")
    if not isinstance(splits, dict):
        raise error(f"{root / MANIFEST} has no 'splits' object")
    for split, info in splits.items():
        shards = info.get("shards") if isinstance(info, dict) else None
        if not isinstance(shards, list):
            raise error(f"{root / MANIFEST}: split {split!r} has no shard list")
        for entry in shards:
            ok = (
                isinstance(entry, dict)
                and _inside(entry.get("path"))
                and isinstance(entry.get("samples"), int)
                and entry["samples"] >= 0
                and ("index" not in entry or _inside(entry["index"]))
            )
            if not ok:
                raise error(f"{root / MANIFEST}: malformed shard entry in split {split!r}: {entry!r:.120}")
    extras = manifest.get("extras", {})
    plain = isinstance(extras, dict) and all(
        isinstance(info, dict) and isinstance(info.get("sha256"), str) and "/" not in name and not name.startswith(".")
        for name, info in extras.items()
    )
    if not plain:
        raise error(f"{root / MANIFEST}: malformed 'extras' (file name -> {{bytes, sha256}}): {extras!r:.120}")


def _listed_files(manifest: dict[str, Any]) -> list[tuple[str, int | None]]:
    """(relative path, recorded size) of every shard, index and extra file the manifest lists."""
    files = [(name, info.get("bytes")) for name, info in (manifest.get("extras") or {}).items()]
    for info in manifest["splits"].values():
        for entry in info["shards"]:
            files.append((entry["path"], entry.get("bytes")))
            if entry.get("index"):
                files.append((entry["index"], entry.get("index_bytes")))
    return files


def check_present(root: Path, manifest: dict[str, Any], error: type[ValueError] = ShardSetError) -> None:
    """Every shard, index and extra file the manifest lists exists, with the recorded size."""
    missing, resized = [], []
    # os.stat on joined strings: a set lists thousands of files, and building a Path for each cost
    # more than the stat itself (30 of 50 ms for the 1,536 files of a 10,000-motion token set).
    base = str(root)
    for rel, size in _listed_files(manifest):
        try:
            actual = os.stat(os.path.join(base, rel)).st_size
        except FileNotFoundError:
            missing.append(rel)
            continue
        if size is not None and actual != size:
            resized.append(f"{rel} ({actual} bytes, the manifest says {size})")
    if missing:
        raise error(f"{root}: {len(missing)} file(s) the manifest lists are missing: {_listing(missing)}")
    if resized:
        raise error(
            f"{root}: {len(resized)} file(s) differ in size from the manifest (damaged or "
            f"truncated): {_listing(resized)}"
        )


def read_shard_manifest(
    root: Path, kind: str, error: type[ValueError] = ShardSetError, hint: str = ""
) -> dict[str, Any]:
    """The manifest of a shard folder of `kind`, checked as the module docstring says ("on open")."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise error(f"no shard set at {root}: {path} is missing{hint}")
    manifest = read_manifest_file(path, error)
    version = manifest.get("schema_version")
    if version != SCHEMA_VERSION:
        raise error(f"{path} has schema version {version}, this code reads {SCHEMA_VERSION}; rebuild the shards")
    if manifest.get("kind") != kind:
        raise error(f"{path} describes {manifest.get('kind')!r}, not {kind.replace('_', ' ')}")
    check_entries(Path(root), manifest, error)
    check_present(Path(root), manifest, error)
    return manifest


def verify_once(
    path: str | Path,
    sha256: str | None,
    data: bytes | memoryview | mmap.mmap | None = None,
    error: type[ValueError] = ShardSetError,
) -> None:
    """Compare the file's SHA-256 (of `data` when given: the file's bytes, already in memory)
    with the manifest's, the first time this process sees the file."""
    if not sha256:
        return
    key = (str(path), sha256)
    if key in _VERIFIED:
        return
    actual = hashlib.sha256(data).hexdigest() if data is not None else sha256_file(path)
    if actual != sha256:
        raise error(
            f"{path} is damaged: its SHA-256 differs from the one in the manifest (restore the file or "
            "rebuild the shard set)"
        )
    _VERIFIED.add(key)


def verify_sample(
    path: str | Path, key: str, data: bytes | memoryview, sha256: str, error: type[ValueError] = ShardSetError
) -> None:
    """Compare one sample's bytes (its members' span in the shard) with the SHA-256 its index records."""
    if hashlib.sha256(data).hexdigest() != sha256:
        raise error(
            f"{path} is damaged: the SHA-256 of sample {key!r} differs from the one in its index (restore the "
            "file or rebuild the shard set)"
        )


def read_verified(path: str | Path, sha256: str | None, error: type[ValueError] = ShardSetError) -> bytes:
    """A whole shard's bytes, checked against the manifest's SHA-256 (once per process); a URL
    (mgpt.data.remote) is read through webdataset's gopen."""
    from mgpt.data.remote import is_remote, read_url  # remote imports this module: imported late

    data = read_url(str(path)) if is_remote(str(path)) else Path(path).read_bytes()
    verify_once(path, sha256, data, error)
    return data


def check_count(path: str | Path, found: int, expected: int, error: type[ValueError] = ShardSetError) -> None:
    if found != expected:
        raise error(f"{path} holds {found} samples, the manifest says {expected}")


def _parse_index(path: Path, data: bytes, samples: int, error: type[ValueError]) -> list[list[Any]]:
    # The collector off while parsing: an index makes ~10 container objects per sample, and with
    # torch loaded the collections they trigger cost 4x the parse (0.23 s against 0.05 s for
    # the 256 indexes of 12,872 samples), which the evaluator's first batch waited for.
    try:
        with collector_paused():
            rows = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise error(f"{path} is not a valid shard index: {err}") from None
    if not isinstance(rows, list):
        raise error(f"{path} is not a shard index (not a list)")
    if len(rows) != samples:
        raise error(f"{path} lists {len(rows)} samples, the manifest says {samples}")
    return rows


def read_index(
    path: str | Path, samples: int, sha256: str | None = None, error: type[ValueError] = ShardSetError
) -> list[list[Any]]:
    """A shard's index of member offsets, verified (once per process) and checked against the sample count."""
    path = Path(path)
    data = path.read_bytes()
    verify_once(path, sha256, data, error)
    return _parse_index(path, data, samples, error)


def _count_samples(path: Path) -> int:
    from mgpt.data.tario import iter_samples  # tario checks shards with this module: imported late

    with open(path, "rb") as f:
        if f.seek(0, 2) == 0:
            return 0
        with mmap.mmap(f.fileno(), 0, prot=mmap.PROT_READ) as mapped:
            view = memoryview(mapped)
            try:
                return sum(1 for _ in iter_samples(view))
            finally:
                view.release()


def _index_problems(root: Path, entry: dict[str, Any]) -> list[str]:
    path = root / entry["index"]
    data = path.read_bytes()
    if entry.get("index_sha256") and hashlib.sha256(data).hexdigest() != entry["index_sha256"]:
        return [f"{entry['index']}: SHA-256 differs from the manifest (damaged)"]
    try:
        _parse_index(path, data, entry["samples"], ShardSetError)
    except ShardSetError as err:
        return [str(err)]
    return []


def _columns_problems(root: Path, manifest: dict[str, Any]) -> list[str]:
    """A token set's columns files hold what its shards hold: each is compared, member for member,
    with the columns made afresh from the split's samples (the build writes exactly those)."""
    from mgpt.data.schema import decode_token_sample  # see _count_samples
    from mgpt.data.tario import iter_samples
    from mgpt.data.token_columns import TokenColumns, columns_file

    problems = []
    extras = manifest.get("extras") or {}
    for split, info in manifest["splits"].items():
        name = columns_file(split)
        if name not in extras:
            continue
        try:
            with collector_paused():
                samples = [
                    decode_token_sample(members)
                    for entry in info["shards"]
                    for members in iter_samples(memoryview((root / entry["path"]).read_bytes()))
                ]
                expected = TokenColumns.from_samples(samples).encode()
        except ValueError as err:  # a sample that does not decode (SchemaError, ShardFormatError)
            problems.append(f"split {split!r}: {err}")
            continue
        try:
            found = TokenColumns.decode((root / name).read_bytes(), name).encode()
        except ValueError as err:
            problems.append(str(err))
            continue
        differ = sorted(member for member in expected if found[member] != expected[member])
        if differ:
            problems.append(f"{name}: does not hold what the split's shards hold (differs in {differ})")
    return problems


def verify_shard_set(root: str | Path) -> dict[str, Any]:
    """Check every file of a shard folder of any kind against its manifest, hashing everything.

    Returns {"kind", "shards", "bytes", "samples", "seconds", "problems": [...]}; raises
    ShardSetError only when the manifest itself is unusable.
    """
    from mgpt.data.tario import ShardFormatError  # see _count_samples

    root = Path(root)
    started = time.perf_counter()
    manifest = read_manifest_file(root / MANIFEST)
    kind = manifest.get("kind")
    if kind not in SHARD_KINDS:
        raise ShardSetError(f"{root / MANIFEST} describes {kind!r}, not a shard set ({', '.join(SHARD_KINDS)})")
    manifest = read_shard_manifest(root, kind)
    problems: list[str] = []
    shards = total_bytes = samples = 0
    for info in manifest["splits"].values():
        for entry in info["shards"]:
            path = root / entry["path"]
            shards, total_bytes = shards + 1, total_bytes + path.stat().st_size
            if entry.get("sha256") and sha256_file(path) != entry["sha256"]:
                problems.append(f"{entry['path']}: SHA-256 differs from the manifest (damaged)")
                continue
            try:
                count = _count_samples(path)
            except (ShardFormatError, UnicodeDecodeError, ValueError) as err:
                problems.append(f"{entry['path']}: {err}")
                continue
            samples += count
            if count != entry["samples"]:
                problems.append(f"{entry['path']}: holds {count} samples, the manifest says {entry['samples']}")
            if entry.get("index"):
                problems += _index_problems(root, entry)
    digests = {name: info.get("sha256") for name, info in (manifest.get("extras") or {}).items()}
    digests.update((manifest.get("stats") or {}).get("sha256", {}))
    for name, digest in digests.items():
        if not (root / name).is_file() or sha256_file(root / name) != digest:
            problems.append(f"{name}: missing or its SHA-256 differs from the manifest (damaged)")
    if kind == "token_shards" and not problems:
        problems += _columns_problems(root, manifest)
    return {
        "kind": kind,
        "shards": shards,
        "bytes": total_bytes,
        "samples": samples,
        "seconds": time.perf_counter() - started,
        "problems": problems,
    }
