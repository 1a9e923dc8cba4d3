"""Map-style view of the same motion shards, for samplers that save their position (exact resume).

The shard writer stores, next to each tar, an index of member offsets
(``shard-XXXXXX.index.json``: ``[[key, {member: [offset, size]}, sample_sha256], ...]``). Item i is found by a
binary search over cumulative shard sizes and read with one ranged read (a sample's members are
contiguous in the tar). The example for item i in epoch e is cut with a generator seeded by
(seed, e, i), so a resumed run reproduces it regardless of worker count or world size.

Opening the view checks every index against the manifest (SHA-256 and sample count); the shards
themselves were checked for presence and size when the shard set opened. A sample's bytes are
checked when it is read, against the SHA-256 its index records (mgpt.data.integrity), so the first
batch waits for 64 samples to be hashed, not the whole set, and a damaged sample is refused before
it is decoded. An index written without per-sample digests (or none, for a shard without an index)
falls back to hashing the whole shard on its first read, once per process.

A shard set given as a URL (mgpt.data.remote) cannot be read by ranges, so each shard of the split
is read whole through webdataset's gopen when the view opens (`read_shard_samples`: checked
against the manifest's SHA-256 and sample count, as the LM stages read token shards) and its
samples stay in memory; item i is then the same sample, in the same order, as from the folder,
so samplers, resume and per-rank batch counts do not change. Memory: the split's shards once.

Use with ``mgpt.data.sampler.ResumableDistributedSampler`` or torchdata's
``StatefulDistributedSampler`` + ``StatefulDataLoader``, and ``collate_fn=dataset.collate_fn()``.
Items hold un-normalised features; the collate function normalises them into the batch.
"""

from __future__ import annotations

import bisect
import functools
from collections.abc import Callable
from typing import Any

import numpy as np
from torch.utils.data import Dataset

from mgpt.data.integrity import check_count, read_index, verify_once, verify_sample
from mgpt.data.loader import ShardSet
from mgpt.data.motion_batch import ExampleSpec, collate_examples, float32_stats, make_example
from mgpt.data.schema import decode_motion_sample
from mgpt.data.tario import index_samples, read_range, read_shard_samples, sample_span


class ShardIndexDataset(Dataset):
    def __init__(
        self, shard_set: ShardSet, split: str, spec: ExampleSpec, *, seed: int = 0, normalize: bool = True
    ) -> None:
        self.spec, self.seed, self.epoch = spec, seed, 0
        self.normalizer = shard_set.normalizer() if normalize else None
        self.urls: list[str] = []
        self.sha256: list[str | None] = []
        self.index: list[list[Any]] = []  # per shard: [[key, {member: [offset, size]}, sha256?], ...]
        self.held: list[list[dict[str, Any]]] | None = [] if shard_set.remote else None  # a URL's samples, per shard
        sizes: list[int] = []
        for entry in shard_set.shards(split):
            if self.held is not None:
                # Members copied out of the shard's buffer as bytes, so the view pickles (spawned
                # loader workers) like the folder's.
                samples = read_shard_samples(entry.url, entry.sha256, entry.samples)
                self.held.append(
                    [{k: bytes(v) if isinstance(v, memoryview) else v for k, v in sample.items()} for sample in samples]
                )
                sizes.append(len(samples))
                continue
            if entry.index_url:
                rows = read_index(entry.index_url, entry.samples, entry.index_sha256)
            else:
                rows = index_samples(entry.url)
                check_count(entry.url, len(rows), entry.samples)
            self.urls.append(entry.url)
            self.sha256.append(entry.sha256)
            self.index.append(rows)
            sizes.append(len(rows))
        self.starts = np.cumsum([0] + sizes).tolist()

    def collate_fn(self) -> Callable[[list[dict[str, Any]]], dict[str, Any]]:
        """Batches like the streaming loader's: padded, masked and normalised (items are raw)."""
        stats = float32_stats(self.normalizer) if self.normalizer is not None else None
        return functools.partial(collate_examples, pad_to=self.spec.window, stats=stats)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.starts[-1]

    def raw(self, i: int) -> dict[str, Any]:
        """{'__key__': key, member: bytes} of item i, read with one ranged read (or held, for a URL)."""
        if not 0 <= i < len(self):
            raise IndexError(f"item {i} is outside 0..{len(self) - 1}")
        shard = bisect.bisect_right(self.starts, i) - 1
        if self.held is not None:
            return dict(self.held[shard][i - self.starts[shard]])
        row = self.index[shard][i - self.starts[shard]]
        key, members = row[0], row[1]
        first, last = sample_span(members)
        blob = memoryview(read_range(self.urls[shard], first, last - first))
        if len(row) > 2:
            verify_sample(self.urls[shard], key, blob, row[2])
        else:
            verify_once(self.urls[shard], self.sha256[shard])  # hashed once per process, then a set lookup
        out: dict[str, Any] = {"__key__": key}
        for name, (off, size) in members.items():
            out[name] = blob[off - first : off - first + size]
        return out

    def __getitem__(self, i: int) -> dict[str, Any]:
        rng = np.random.default_rng([self.seed, self.epoch, int(i)])
        return make_example(decode_motion_sample(self.raw(int(i))), self.spec, rng)
