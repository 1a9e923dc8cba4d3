"""Size and SHA-256 of every file of a checkpoint, recorded in its COMPLETE marker and verified
before the checkpoint is read.

COMPLETE is JSON: {"format": "mgpt-checkpoint/1", "world_size": W, "files": {name: {"bytes": n,
"sha256": hex, "rank": r}}}. Each rank hashes the files it wrote itself (its `.distcp` files; rank
0 also `.metadata`, the trainer state and the run's extra files), right after writing them, while
they are still in that node's page cache: W ranks hash in parallel and no rank reads another
node's files. The lists are gathered to rank 0, which writes COMPLETE once every rank has
finished (the gather is the barrier). Verifying splits the files over the ranks the same way
(rank r checks files r, r + W, ...) and gathers the problems, so every rank raises the same error
and none waits in a collective for a rank that failed.

The size is always checked; the SHA-256 pass (one read of the checkpoint) can be skipped for very
large checkpoints. A COMPLETE marker holding "ok" comes from before digests existed: such a
checkpoint loads with a warning that it was not verified.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch.distributed as dist

from mgpt.checkpoint.folders import COMPLETE_MARKER, METADATA_FILE, CheckpointError
from mgpt.devices import rank_world
from mgpt.hashing import sha256_file

DIGESTS_FORMAT = "mgpt-checkpoint/1"
LEGACY_MARKER = "ok"
_SHOWN_PROBLEMS = 5
# Checkpoints this process has verified in full (folder, COMPLETE's text): reading one checkpoint
# twice in a run (init_from's vocabulary, then its weights) hashes it once. Only without a process
# group, where no other rank could be left waiting in the gather of a verification we skip.
_VERIFIED: set[tuple[str, str]] = set()


def file_digests(folder: Path, names: Iterable[str], rank: int) -> dict[str, dict[str, Any]]:
    """{name: {bytes, sha256, rank}} of files of `folder` written by `rank`."""
    return {
        name: {"bytes": (folder / name).stat().st_size, "sha256": sha256_file(folder / name), "rank": rank}
        for name in sorted(set(names))
    }


def gather_digests(mine: dict[str, dict[str, Any]]) -> list[dict[str, dict[str, Any]]]:
    """Collective: every rank's digests, in rank order (one process: just `mine`)."""
    _, world = rank_world()
    if world == 1:
        return [mine]
    gathered: list[Any] = [None] * world
    dist.all_gather_object(gathered, mine)
    return gathered


def write_complete(folder: Path, per_rank: list[dict[str, dict[str, Any]]]) -> None:
    """Write COMPLETE with the digests of every rank (rank 0, after gather_digests)."""
    files: dict[str, dict[str, Any]] = {}
    for digests in per_rank:
        twice = sorted(set(files) & set(digests))
        if twice:
            raise CheckpointError(f"{folder}: more than one rank reports writing {twice[:3]}")
        files.update(digests)
    record = {"format": DIGESTS_FORMAT, "world_size": len(per_rank), "files": dict(sorted(files.items()))}
    (folder / COMPLETE_MARKER).write_text(json.dumps(record, indent=1) + "\n")


def read_digests(folder: Path) -> dict[str, dict[str, Any]] | None:
    """The digests COMPLETE records; None for a checkpoint written before digests existed."""
    path = folder / COMPLETE_MARKER
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CheckpointError(f"{folder} is not a complete checkpoint (no {COMPLETE_MARKER} marker)") from None
    except (OSError, UnicodeDecodeError) as err:
        raise CheckpointError(f"cannot read {path}: {err}") from None
    if text.strip() == LEGACY_MARKER:
        return None
    try:
        record = json.loads(text)
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{path} is damaged: not valid JSON ({err})") from None
    files = record.get("files") if isinstance(record, dict) else None
    if not isinstance(record, dict) or record.get("format") != DIGESTS_FORMAT or not isinstance(files, dict):
        raise CheckpointError(f"{path} is not a checkpoint marker of format {DIGESTS_FORMAT}")
    for name, entry in files.items():
        if (
            not isinstance(entry, dict)
            or not isinstance(entry.get("bytes"), int)
            or not isinstance(entry.get("sha256"), str)
            or Path(name).is_absolute()
            or ".." in Path(name).parts
        ):
            raise CheckpointError(f"{path}: the entry of {name!r} is malformed")
    if METADATA_FILE not in files:
        raise CheckpointError(f"{path} records no digest of {METADATA_FILE}: not a checkpoint this code wrote")
    return files


def check_files(folder: Path, files: dict[str, dict[str, Any]], sha256: bool) -> list[str]:
    """What is wrong with these files: missing, another size, another SHA-256 (when `sha256`)."""
    problems = []
    for name, entry in files.items():
        path = folder / name
        if not path.is_file():
            problems.append(f"{name} is missing")
        elif path.stat().st_size != entry["bytes"]:
            problems.append(f"{name} is {path.stat().st_size} bytes, COMPLETE records {entry['bytes']}")
        elif sha256 and sha256_file(path) != entry["sha256"]:
            problems.append(f"{name} does not match its SHA-256 in COMPLETE (the file is damaged)")
    return problems


def verify_checkpoint(folder: Path, sha256: bool = True) -> None:
    """Collective under torch.distributed: raise CheckpointError naming every damaged file."""
    folder = Path(folder)
    files = read_digests(folder)
    if files is None:
        warnings.warn(
            f"{folder} was written before checkpoints carried digests: its files are not verified", stacklevel=2
        )
        return
    rank, world = rank_world()
    seen = (str(folder.resolve()), (folder / COMPLETE_MARKER).read_text(encoding="utf-8"))
    if world == 1 and seen in _VERIFIED:
        return
    names = sorted(files)[rank::world]
    mine = check_files(folder, {n: files[n] for n in names}, sha256)
    problems = mine if world == 1 else [p for part in _gather_problems(mine, world) for p in part]
    if problems:
        more = f" and {len(problems) - _SHOWN_PROBLEMS} more" if len(problems) > _SHOWN_PROBLEMS else ""
        raise CheckpointError(f"checkpoint {folder} is damaged: {'; '.join(sorted(problems)[:_SHOWN_PROBLEMS])}{more}")
    if world == 1 and sha256:
        _VERIFIED.add(seen)


def _gather_problems(mine: list[str], world: int) -> list[list[str]]:
    gathered: list[Any] = [None] * world
    dist.all_gather_object(gathered, mine)
    return gathered
