"""The tokenizer stage's data when `data.shards` is a URL (mgpt.data.remote): training windows
from the streaming reader (mgpt.data.loader.ShardStream: equal batch counts on every rank, a
resumable (epoch, batches) position), validation on whole motions streamed in order."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from torch.utils.data import IterableDataset, get_worker_info

from mgpt.data.loader import ShardSet
from mgpt.data.schema import decode_motion_sample
from mgpt.data.tario import iter_shard


class StreamedWholeMotions(IterableDataset):
    """Every motion of a split, un-normalised (the collate normalises), its first `max_frames`
    frames. Each of the R x W reading slots (ranks x workers) streams the split and keeps samples
    slot, slot + R*W, ...:
    a stream cannot skip, and validation sets are small. Ranks may hold different counts, as in
    the folder reader's validation (no collective runs per batch)."""

    def __init__(self, shard_set: ShardSet, split: str, max_frames: int | None, rank: int, world_size: int) -> None:
        self.shards = shard_set.shards(split)
        self.max_frames, self.rank, self.world = max_frames, rank, world_size

    def __iter__(self) -> Iterator[dict[str, Any]]:
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
        slot, slots = self.rank * workers + worker, self.world * workers
        position = 0
        for entry in self.shards:
            for raw in iter_shard(entry.url, sha256=entry.sha256, samples=entry.samples):
                if position % slots == slot:
                    sample = decode_motion_sample(raw)
                    feats = sample.features[: self.max_frames] if self.max_frames else sample.features
                    yield {"id": sample.meta.id, "features": feats, "caption": "", "tokens": [], "repeat": False}
                position += 1
