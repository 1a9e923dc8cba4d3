"""File and folder hashes recorded in manifests (shards, token shards, bundles, builds).

A folder has one hash everywhere (a bundle's manifest, the tokenizer a token-shard manifest was
made with, the sources of a bundle), so two manifests that name the same folder can be compared.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            digest.update(block)
    return digest.hexdigest()


def file_hashes(folder: str | Path, skip: frozenset[str] = frozenset()) -> dict[str, str]:
    """SHA-256 of every file under `folder` by POSIX relative path (names in `skip` left out)."""
    folder = Path(folder)
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.relative_to(folder).as_posix() not in skip)
    return {p.relative_to(folder).as_posix(): sha256_file(p) for p in files}


def folder_digest(hashes: dict[str, str]) -> str:
    """One SHA-256 for a folder: over the sorted `path<TAB>sha256` lines of its files."""
    lines = "".join(f"{path}\t{digest}\n" for path, digest in sorted(hashes.items()))
    return hashlib.sha256(lines.encode()).hexdigest()


def folder_sha256(folder: str | Path) -> str:
    """The folder hash of every file under `folder`."""
    return folder_digest(file_hashes(folder))
