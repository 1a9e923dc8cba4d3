"""Read token shards (motions tokenised by a trained VQ-VAE; written by
data_pipelines/build_token_shards.py) and instruction-pair shards (data_pipelines/build_instruction_pairs.py).

Layout: <root>/manifest.json (kind "token_shards", the tokenizer and the source motion shards
with their hashes, splits with their shard lists) and <root>/<split>/shard-XXXXXX.tar (+ .index.json),
one token shard per motion shard, same samples in the same order. Samples follow
mgpt/data/schema.py (codes int16, captions with timing, meta). Token sets also hold each split as
columns (<root>/token_columns-<split>.tar, mgpt/data/token_columns.py), which the LM stages read.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mgpt.data.collector import collector_paused
from mgpt.data.integrity import ShardSetError, check_count, read_shard_manifest, read_verified
from mgpt.data.remote import UrlRoot, is_remote, read_remote_manifest
from mgpt.data.schema import SchemaError, TokenSample, decode_token_sample
from mgpt.data.tario import read_shard_samples
from mgpt.data.token_columns import TokenColumns, columns_file

log = logging.getLogger(__name__)

TOKEN_SHARDS_KIND = "token_shards"
PAIR_SHARDS_KIND = "pair_shards"
_BUILDERS = {TOKEN_SHARDS_KIND: "build_token_shards.py", PAIR_SHARDS_KIND: "build_instruction_pairs.py"}


class TokenShardError(ShardSetError):
    """A token shard folder that is missing, of another kind or version, or disagrees with its manifest."""


class TokenShardSet:
    """A token-shard folder (or, with kind=PAIR_SHARDS_KIND, an instruction-pair one), or its URL.

    Opening checks the manifest and the presence and sizes of the shards; each shard's SHA-256
    and sample count are checked as it is read (mgpt.data.integrity). Problems raise `error`."""

    def __init__(
        self, root: str | Path, kind: str = TOKEN_SHARDS_KIND, error: type[ValueError] = TokenShardError
    ) -> None:
        self.error = error
        # A URL (mgpt.data.remote) is kept as a string that joins like a Path; its shards are read whole.
        if is_remote(str(root)):
            self.root: Any = UrlRoot(str(root))
            self.manifest: dict[str, Any] = read_remote_manifest(self.root, kind)
            return
        self.root = Path(root)
        self.manifest = read_shard_manifest(
            self.root, kind, error, f" (build them with data_pipelines/{_BUILDERS[kind]})"
        )

    @property
    def splits(self) -> list[str]:
        return sorted(self.manifest["splits"])

    @property
    def codebook_size(self) -> int:
        return int(self.manifest["tokenizer"]["codebook_size"])

    @property
    def frames_per_code(self) -> int:
        return int(self.manifest["tokenizer"]["frames_per_code"])

    def shard_paths(self, split: str) -> list[Path]:
        if split not in self.manifest["splits"]:
            raise self.error(f"split {split!r} is not in {self.root} (has {', '.join(self.splits) or 'none'})")
        return [self.root / s["path"] for s in self.manifest["splits"][split]["shards"]]

    def iter_members(self, split: str) -> Iterator[dict[str, Any]]:
        """Every sample's members in shard order; checks each shard's count against the manifest."""
        for entry, path in zip(self.manifest["splits"][split]["shards"], self.shard_paths(split), strict=True):
            yield from read_shard_samples(path, entry.get("sha256"), int(entry["samples"]), self.error)

    def read_split(self, split: str) -> list[TokenSample]:
        # ~10 objects per sample, all kept; in a profile of 12,872 samples the decoding took
        # 2.9 s with the collections and 1.3 s without.
        with collector_paused():
            return [decode_token_sample(members) for members in self.iter_members(split)]

    def columns(self, split: str) -> TokenColumns:
        """The split as columns: the columns file when the set has one (checked against the
        manifest's SHA-256 and sample count), else every sample decoded (a set built before the
        file existed), with a log line saying so."""
        self.shard_paths(split)  # an unknown split fails here, naming the splits there are
        entry = (self.manifest.get("extras") or {}).get(columns_file(split))
        if entry is None:
            log.info(
                "%s has no %s (built before it existed): decoding every sample of split %r before the "
                "first batch; rebuild the token shards to skip this",
                self.root,
                columns_file(split),
                split,
            )
            with collector_paused():
                return TokenColumns.from_samples(self.read_split(split))
        path = self.root / columns_file(split)
        try:
            columns = TokenColumns.decode(read_verified(path, entry["sha256"], self.error), str(path))
        except SchemaError as err:
            raise self.error(str(err)) from None
        check_count(path, len(columns), int(self.manifest["splits"][split]["samples"]), self.error)
        return columns
