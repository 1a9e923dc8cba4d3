"""Map-style view of the same motion shards, for samplers that save their position (exact resume).

The shard writer stores, next to each tar, an index of member offsets
(``shard-XXXXXX.index.json``: ``[[key, {member: [offset, size]}, sample_sha256], ...]``). Item i is found by a
binary search over cumulative shard sizes and viewed in its shard's memory map (a sample's members
are contiguous in the tar). The example for item i in epoch e is cut with a generator seeded by
(seed, e, i), so a resumed run reproduces it regardless of worker count or world size.

Opening the view checks every index against the manifest (SHA-256 and sample count); the shards
themselves were checked for presence and size when the shard set opened. A sample's bytes are
checked when it is first read in a process, against the SHA-256 its index records
(mgpt.data.integrity), so the first batch waits for 64 samples to be hashed, not the whole set, and
a damaged sample is refused before it is decoded. An index written without per-sample digests (or
none, for a shard without an index) falls back to hashing the whole shard on its first read, once
per process.

Later reads of an item in the same process are not hashed again, and `motion_frames` views only
the frames it is asked for (a window: about half of a sample's bytes), at the offset where the
first, checked read found them; `motion_sample` keeps a motion's meta and captions once decoded
(about a kilobyte per motion) and views its features the same way. What the digest guards against is damage at rest (a bad
copy, a truncated or half-written file, bit rot) present when the run reads the set; every sample
is checked before its first use, so that guarantee holds. A shard rewritten under a running reader
is not supported (as for every reader of the set, which all memory-map local shards).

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
from dataclasses import dataclass
from typing import Any

import numpy as np
from torch.utils.data import Dataset

from mgpt.data.integrity import check_count, read_index, verify_once, verify_sample
from mgpt.data.loader import ShardSet
from mgpt.data.motion_batch import ExampleSpec, collate_examples, float32_stats, make_example
from mgpt.data.records import Caption
from mgpt.data.schema import MOTION_FEATURE_DTYPE, MotionMeta, MotionSample, decode_motion_sample
from mgpt.data.tario import ShardFormatError, index_samples, map_shard, read_shard_samples, sample_span


@dataclass(frozen=True)
class FeatureSpan:
    """Where an item's features lie in its shard, learned from its first (checked) read."""

    id: str
    shard: int
    offset: int  # of the first value of frame 0 in the shard file
    frames: int
    dim: int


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
        self._checked: set[int] = set()  # items whose bytes this process has checked
        self._spans: dict[int, FeatureSpan] = {}
        self._described: dict[int, tuple[MotionMeta, list[Caption]]] = {}
        self._maps: dict[int, memoryview] = {}  # shard -> its bytes, memory-mapped on first use

    def __getstate__(self) -> dict[str, Any]:
        # A spawned worker maps the shards itself; what this process checked stays valid.
        return {**self.__dict__, "_maps": {}}

    def _bytes(self, shard: int, offset: int, size: int) -> memoryview:
        """Bytes [offset, offset + size) of a shard, a view of its memory map: no copy, and the
        pages are the page cache's, shared by every loader worker (no per-worker cache of
        samples is needed to avoid re-reading them)."""
        mapped = self._maps.get(shard)
        if mapped is None:
            mapped = self._maps[shard] = map_shard(self.urls[shard], populate=False)
        if offset + size > len(mapped):
            raise ShardFormatError(
                f"{self.urls[shard]}: wanted bytes up to {offset + size}, the file has {len(mapped)} (truncated?)"
            )
        return mapped[offset : offset + size]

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
        blob = self._bytes(shard, first, last - first)
        if i not in self._checked:
            if len(row) > 2:
                verify_sample(self.urls[shard], key, blob, row[2])
            else:
                verify_once(self.urls[shard], self.sha256[shard])  # hashed once per process, then a set lookup
            self._checked.add(i)
        out: dict[str, Any] = {"__key__": key}
        for name, (off, size) in members.items():
            out[name] = blob[off - first : off - first + size]
        return out

    def motion_frames(self, i: int, cut: Callable[[int], tuple[int, int]]) -> tuple[str, np.ndarray]:
        """(sample id, features[first:stop]) of item i, un-normalised, where (first, stop) =
        cut(number of frames). The first call for an item reads, checks and decodes the whole
        sample (every schema check) and remembers where its features lie; later calls view only
        frames [first, stop) of the shard's memory map (a URL's held samples are sliced)."""
        span = self._spans.get(i)
        if span is None:
            sample = decode_motion_sample(self.raw(i), captions=False)
            first, stop = cut(sample.features.shape[0])
            self._remember(i, sample.meta.id, sample.features)
            return sample.meta.id, sample.features[first:stop]
        return span.id, self._frames(span, *cut(span.frames))

    def motion_sample(self, i: int) -> MotionSample:
        """Item i with its captions. The first call reads, checks and decodes the whole sample and
        keeps its meta and captions (about a kilobyte per motion, per process); later calls view
        its features in the memory map and reuse them: no JSON is parsed twice."""
        kept = self._described.get(i)
        if kept is None:
            sample = decode_motion_sample(self.raw(i))
            if self._remember(i, sample.meta.id, sample.features):
                self._described[i] = (sample.meta, sample.captions)
            return sample
        span = self._spans[i]
        return MotionSample(kept[0], self._frames(span, 0, span.frames), kept[1])

    def _frames(self, span: FeatureSpan, first: int, stop: int) -> np.ndarray:
        row_bytes = span.dim * MOTION_FEATURE_DTYPE.itemsize
        data = self._bytes(span.shard, span.offset + first * row_bytes, (stop - first) * row_bytes)
        return np.frombuffer(data, dtype=MOTION_FEATURE_DTYPE).reshape(stop - first, span.dim)

    def _remember(self, i: int, sample_id: str, features: np.ndarray) -> bool:
        """Keep where item i's (just checked and decoded) features lie; False where they cannot be
        viewed later: a URL's held samples, or a Fortran-ordered array (not a run of frames)."""
        if self.held is not None or not features.flags.c_contiguous:
            return False
        shard = bisect.bisect_right(self.starts, i) - 1
        offset, size = self.index[shard][i - self.starts[shard]][1]["features.npy"]
        header = size - features.nbytes  # decode_motion_sample checked the payload's size and dtype
        self._spans[i] = FeatureSpan(sample_id, shard, offset + header, features.shape[0], features.shape[1])
        return True

    def __getitem__(self, i: int) -> dict[str, Any]:
        rng = np.random.default_rng([self.seed, self.epoch, int(i)])
        return make_example(decode_motion_sample(self.raw(int(i))), self.spec, rng)
