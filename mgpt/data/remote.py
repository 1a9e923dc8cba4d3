"""Shard sets that live elsewhere: `data.shards` as a URL instead of a folder.

    data.shards=https://example.org/datasets/hml3d/shards      # manifest.json, train/shard-....tar below it
    data.shards=s3://bucket/hml3d/shards                        # read with `aws s3 cp URL -`
    data.shards='pipe:ssh host cat /data/hml3d/shards/{}'       # {} is where a file's path goes

Every file of the set (the manifest, the statistics, the shards) is opened through webdataset's
gopen (`pipe:`, `http(s)://` through curl, `gs://` ...). webdataset 1.0.2 has no `s3://` scheme, so
s3 URLs go through the AWS command line as a pipe. Every remote shard is checked against the
manifest's SHA-256. The tokenizer stage streams its training motion shards (mgpt.data.loader: no
index, no seeking; hashed while they stream); the rest is read shard by shard whole
(mgpt.data.tario.read_shard_samples): token and pair shards for the LM stages, motion shards for
the evaluator stage and the tokenizer's validation split (mgpt.data.random_access).
"""

from __future__ import annotations

import io
import json
from typing import IO, Any

import numpy as np

from mgpt.data.schema import SCHEMA_VERSION

PLACEHOLDER = "{}"


class RemoteShardError(ValueError):
    pass


def is_remote(root: str) -> bool:
    return "://" in str(root) or str(root).startswith("pipe:")


def member_url(root: str, rel: str) -> str:
    """The URL of the file at `rel` (a path inside the shard set) under `root`."""
    root = str(root)
    if PLACEHOLDER in root:
        return root.replace(PLACEHOLDER, rel)
    if root.startswith("pipe:"):
        raise RemoteShardError(
            f"data.shards={root!r}: a pipe: command needs {PLACEHOLDER} where a file's path goes, "
            f"e.g. 'pipe:cat /data/shards/{PLACEHOLDER}'"
        )
    return root.rstrip("/") + "/" + rel


def open_url(url: str) -> IO[bytes]:
    from webdataset.gopen import gopen  # webdataset only for remote shards

    if url.startswith("s3://"):
        return gopen(f"pipe:aws s3 cp {url} -", "rb")
    return gopen(url, "rb")


def read_url(url: str) -> bytes:
    try:
        with open_url(url) as stream:
            data = stream.read()
    except Exception as err:  # gopen raises OSError/IOError/ValueError by scheme; all mean "not readable"
        raise RemoteShardError(f"cannot read {url}: {' '.join(str(err).split())}") from None
    if not data:
        raise RemoteShardError(f"cannot read {url}: nothing came back")
    return data


def read_json(url: str) -> dict[str, Any]:
    try:
        value = json.loads(read_url(url))
    except ValueError as err:
        raise RemoteShardError(f"{url} is not valid JSON: {err}") from None
    if not isinstance(value, dict):
        raise RemoteShardError(f"{url} does not hold a JSON object")
    return value


def load_npy(data: bytes) -> np.ndarray:
    return np.load(io.BytesIO(data), allow_pickle=False)


class UrlRoot(str):
    """A shard-set URL that joins like a Path (`root / "manifest.json"`), for code shared with folders."""

    def __truediv__(self, rel: str) -> str:
        return member_url(self, str(rel))


def read_remote_manifest(root: str, kind: str) -> dict[str, Any]:
    """The manifest of a remote shard set, checked like a folder's (kind, schema, shard entries);
    the shards' presence and hashes are checked when they stream."""
    from mgpt.data.integrity import MANIFEST, check_entries  # integrity imports this module: imported late

    url = member_url(root, MANIFEST)
    manifest = read_json(url)
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise RemoteShardError(
            f"{url} has schema version {manifest.get('schema_version')}, this code reads "
            f"{SCHEMA_VERSION}; rebuild the shards"
        )
    if manifest.get("kind") != kind:
        raise RemoteShardError(f"{url} describes {manifest.get('kind')!r}, not {kind.replace('_', ' ')}")
    check_entries(UrlRoot(root), manifest, RemoteShardError)  # type: ignore[arg-type]
    return manifest
