"""Streaming loader over motion shards: shard list -> ranks -> workers -> decode -> example -> batch.

Why not webdataset's own split_by_node/split_by_worker/shuffle stages: in webdataset 1.0.2 the
shard shuffle runs after the node split (a rank reads the same shards every epoch) and uneven
shards give ranks different batch counts, which hangs DDP (docs/environment-notes.md). This module does
the same job as a pure function of (manifest, seed, epoch, rank, world, workers):

1. Shard order: a permutation drawn from (seed, epoch) (identity when shuffle is off).
2. Slots: R ranks x W workers = R*W slots; slot s = rank * W + worker. With at least R*W shards,
   slot s reads shards order[s], order[s + R*W], ...; with fewer, each shard is shared by the slots
   that map onto it and each of them keeps every k-th sample of it (k = slots sharing the shard).
3. Equal counts: every slot yields the same number of samples, the most any slot can own under
   any shard order (so the count does not change between epochs either). A slot with fewer re-reads
   some of its own samples (drawn from (seed, epoch, slot), flagged ``repeat`` in the batch and
   counted by ``EpochPlan.repeats``). With the writer's shard rule (shard count a multiple of R*W,
   shard sizes equal) nothing repeats and every sample is seen exactly once per epoch. Since every
   slot yields the same count, every rank yields the same number of batches: no DDP hang.
4. Inside a slot: samples pass a shuffle buffer seeded by (seed, epoch, slot), then are cut into
   examples (random window / caption pick, same generator family), normalised and batched.

Rank and world size come from explicit arguments, else mgpt.devices.rank_world, when the stream
is built (in the parent: forked workers share its view). The epoch comes from ``ShardLoader.set_epoch`` / an ``epoch_fn`` (the
DataModule passes the trainer's current epoch) or counts up by one per ``iter()``.
"""

from __future__ import annotations

import itertools
import multiprocessing
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from mgpt.data.integrity import ShardSetError, read_index, read_shard_manifest, verify_once
from mgpt.data.motion_batch import ExampleSpec, below, collate_examples, float32_stats, make_example
from mgpt.data.remote import UrlRoot, is_remote, load_npy, read_remote_manifest, read_url
from mgpt.data.schema import decode_motion_sample
from mgpt.data.tario import is_local, iter_shard
from mgpt.devices import rank_world
from mgpt.motion.normalizer import Normalizer


@dataclass(frozen=True)
class ShardEntry:
    url: str
    samples: int
    index_url: str | None = None
    sha256: str | None = None  # of the tar, as the manifest records it
    index_sha256: str | None = None


class ShardSet:
    """A motion shard folder as described by its manifest.json (written by mgpt.data.shards).

    Opening it checks the manifest and that every listed file exists with its recorded size
    (mgpt.data.integrity); readers check each shard's SHA-256 the first time they read it.
    """

    def __init__(self, root: str | Path) -> None:
        # A URL (mgpt.data.remote) is kept as a string that joins like a Path.
        self.remote = is_remote(str(root))
        self.root: Any = UrlRoot(str(root)) if self.remote else Path(root)
        if self.remote:
            self.manifest = read_remote_manifest(self.root, "motion_shards")
        else:
            self.manifest = read_shard_manifest(
                self.root, "motion_shards", hint=" (build one with data_pipelines/build_motion_shards.py)"
            )

    @property
    def splits(self) -> list[str]:
        return sorted(self.manifest["splits"])

    @property
    def feature_dim(self) -> int:
        return int(self.manifest["feature_dim"])

    @property
    def skeleton(self) -> str:
        return str(self.manifest.get("skeleton") or "humanml3d")

    def shards(self, split: str) -> list[ShardEntry]:
        if split not in self.manifest["splits"]:
            raise ShardSetError(f"split {split!r} is not in {self.root} (has {', '.join(self.splits)})")
        return [
            ShardEntry(
                str(self.root / s["path"]),
                int(s["samples"]),
                str(self.root / s["index"]) if s.get("index") and not self.remote else None,
                s.get("sha256"),
                s.get("index_sha256"),
            )
            for s in self.manifest["splits"][split]["shards"]
        ]

    def normalizer(self) -> Normalizer:
        """The Normalizer of the statistics the shard builder computed over the train split."""
        stats = self.manifest["stats"]
        arrays = []
        for name in (stats["mean"], stats["std"]):
            if self.remote:
                data = read_url(self.root / name)
                verify_once(self.root / name, stats.get("sha256", {}).get(name), data)
                arrays.append(load_npy(data))
            else:
                verify_once(self.root / name, stats.get("sha256", {}).get(name))
                arrays.append(np.load(self.root / name, allow_pickle=False))
        return Normalizer(*arrays)


# A slot's reading unit: keep samples i of shard `shard` with i % stride == offset.
Unit = tuple[int, int, int]


def _unit_count(sizes: list[int], unit: Unit) -> int:
    shard, offset, stride = unit
    return max(0, (sizes[shard] - offset + stride - 1) // stride)


@dataclass
class EpochPlan:
    units: list[list[Unit]]  # per slot
    own: list[int]  # samples each slot reads
    per_slot: int  # samples each slot yields (own + repeats)

    @property
    def repeats(self) -> int:
        return sum(self.per_slot - n for n in self.own)


def plan_epoch(sizes: list[int], slots: int, seed: int, epoch: int, shuffle: bool) -> EpochPlan:
    """Which samples each slot reads this epoch (see the module docstring)."""
    if sum(sizes) == 0:
        raise ShardSetError("the split holds no samples")
    n = len(sizes)
    order = np.random.default_rng([seed, epoch]).permutation(n) if shuffle else np.arange(n)
    units: list[list[Unit]] = []
    for s in range(slots):
        if n >= slots:
            units.append([(int(order[i]), 0, 1) for i in range(s, n, slots)])
        else:
            stride = len(range(s % n, slots, n))
            units.append([(int(order[s % n]), s // n, stride)])
    own = [sum(_unit_count(sizes, u) for u in us) for us in units]
    return EpochPlan(units=units, own=own, per_slot=per_slot_bound(sizes, slots))


def per_slot_bound(sizes: list[int], slots: int) -> int:
    """Samples every slot yields in any epoch: the most a slot can own under any shard order, so
    the batch count (len of the loader) is the same in every epoch."""
    n = len(sizes)
    if n >= slots:
        return sum(sorted(sizes, reverse=True)[: -(-n // slots)])
    return -(-max(sizes) // (slots // n))


class ShardStream(IterableDataset):
    """Batches of one split, for one rank; iterate it through ShardLoader (or a DataLoader with
    batch_size=None and the same num_workers)."""

    def __init__(
        self,
        shard_set: ShardSet,
        split: str,
        spec: ExampleSpec,
        batch_size: int,
        *,
        seed: int = 0,
        shuffle: bool = True,
        shuffle_buffer: int = 1000,
        normalize: bool = True,
        num_workers: int = 0,
        rank: int | None = None,
        world_size: int | None = None,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        self.shards = shard_set.shards(split)
        self.sizes = [s.samples for s in self.shards]
        self.spec, self.batch_size, self.seed = spec, batch_size, seed
        self.shuffle, self.shuffle_buffer = shuffle, shuffle_buffer
        self.normalizer = shard_set.normalizer() if normalize else None
        self.stats = float32_stats(self.normalizer) if self.normalizer is not None else None
        self.num_workers = num_workers
        self.rank, self.world_size = rank_world() if rank is None or world_size is None else (rank, world_size)
        if not 0 <= self.rank < self.world_size:
            raise ValueError(f"rank {self.rank} is outside world size {self.world_size}")
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def plan(self) -> EpochPlan:
        return plan_epoch(self.sizes, self.world_size * max(1, self.num_workers), self.seed, self.epoch, self.shuffle)

    def _batches_per_slot(self, per_slot: int) -> int:
        return -(-per_slot // self.batch_size)

    def __len__(self) -> int:
        """Batches this rank yields in the current epoch (the same on every rank)."""
        return max(1, self.num_workers) * self._batches_per_slot(self.plan().per_slot)

    def _raw(self, units: list[Unit]) -> Iterator[dict[str, Any]]:
        for shard, offset, stride in units:
            entry = self.shards[shard]
            index = None
            if entry.index_url is not None and is_local(entry.url):
                index = read_index(entry.index_url, entry.samples, entry.index_sha256)
            yield from iter_shard(entry.url, index, offset, stride, sha256=entry.sha256, samples=entry.samples)

    def _slot_samples(
        self, plan: EpochPlan, slot: int, rng: np.random.Generator
    ) -> Iterator[tuple[dict[str, Any], bool]]:
        units, own = plan.units[slot], plan.own[slot]
        missing = plan.per_slot - own
        if own == 0:  # more slots than samples: this slot re-reads a shard it does not own
            units = [(plan.units[0][0][0], 0, 1)]
        pool = own or self.sizes[units[0][0]]
        picks = np.bincount(rng.choice(pool, size=missing, replace=missing > pool), minlength=pool) if missing else None
        held: list[dict[str, Any]] = []
        for pos, raw in enumerate(self._raw(units)):
            if own:
                yield raw, False
            if picks is not None and picks[pos]:
                held.extend([raw] * int(picks[pos]))
        for raw in held:
            yield raw, True

    def _shuffled(self, items: Iterator[Any], rng: np.random.Generator) -> Iterator[Any]:
        """Shuffle buffer that starts yielding after a couple of batches' worth of samples and
        grows to `shuffle_buffer` (two reads per yield), so the first batch comes quickly."""
        if not self.shuffle or self.shuffle_buffer <= 1:
            yield from items
            return
        initial = min(self.shuffle_buffer, 2 * self.batch_size)
        buffer: list[Any] = []
        for item in items:
            buffer.append(item)
            if len(buffer) < self.shuffle_buffer:
                extra = next(items, None)
                if extra is not None:
                    buffer.append(extra)
            if len(buffer) >= initial:
                j = below(rng, len(buffer))
                buffer[j], buffer[-1] = buffer[-1], buffer[j]
                yield buffer.pop()
        rng.shuffle(buffer)
        yield from buffer

    def __iter__(self) -> Iterator[dict[str, Any]]:
        rank, world = self.rank, self.world_size
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
        if workers != max(1, self.num_workers):
            raise RuntimeError(
                f"ShardStream was built for {self.num_workers} workers but runs under {workers}; "
                "pass the DataLoader's num_workers so every rank yields the same batch count"
            )
        plan = plan_epoch(self.sizes, world * workers, self.seed, self.epoch, self.shuffle)
        slot = rank * workers + worker
        seeds = [self.seed, self.epoch, slot]
        pick_rng, buffer_rng, example_rng = (np.random.default_rng(seeds + [k]) for k in (1, 2, 3))
        batch: list[dict[str, Any]] = []
        for raw, repeat in self._shuffled(self._slot_samples(plan, slot, pick_rng), buffer_rng):
            sample = decode_motion_sample(raw, captions=self.spec.window is None)
            batch.append(make_example(sample, self.spec, example_rng, repeat=repeat))
            if len(batch) == self.batch_size:
                yield collate_examples(batch, pad_to=self.spec.window, stats=self.stats)
                batch = []
        if batch:
            yield collate_examples(batch, pad_to=self.spec.window, stats=self.stats)


def _already_collated(batch: dict[str, Any]) -> dict[str, Any]:
    return batch


def _fork_context() -> Any:
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork") if "fork" in methods else None


class ShardLoader(DataLoader):
    """DataLoader over a ShardStream that sets the stream's epoch before workers fork.

    Workers are not persistent: each epoch forks fresh ones that see the new epoch.

    Resumable position: an epoch's batches are a pure function of (seed, epoch, rank, world,
    workers), so the position is (epoch, batches consumed), counted by `advance` (the training
    callback DataPosition calls it after each batch). A stream cannot seek, so a resumed loader
    reads the epoch again from its start and drops the batches already consumed before yielding;
    the next batch is then exactly the one the stopped run would have trained on, provided the
    world size and worker count are the same (they decide which samples each rank streams).
    """

    def __init__(self, stream: ShardStream, epoch_fn: Callable[[], int | None] | None = None, **kwargs: Any) -> None:
        workers = stream.num_workers
        if workers > 0:
            kwargs.setdefault("multiprocessing_context", _fork_context())
        # collate_fn: batches come collated from the stream; the default would walk every list again.
        super().__init__(
            stream,
            batch_size=None,
            num_workers=workers,
            persistent_workers=False,
            collate_fn=_already_collated,
            **kwargs,
        )
        self.epoch_fn = epoch_fn
        self.next_epoch = 0
        self.position = {"epoch": 0, "batches": 0}
        self._skip: dict[str, int] | None = None

    def set_epoch(self, epoch: int) -> None:
        self.next_epoch = int(epoch)

    def advance(self, batches: int = 1) -> None:
        self.position["batches"] += batches

    def state_dict(self) -> dict[str, int]:
        return dict(self.position)

    def load_state_dict(self, state: dict[str, int]) -> None:
        self._skip = {"epoch": int(state["epoch"]), "batches": int(state["batches"])}

    def __iter__(self) -> Any:
        epoch = self.epoch_fn() if self.epoch_fn is not None else None
        epoch = self.next_epoch if epoch is None else epoch
        stream: ShardStream = self.dataset  # type: ignore[assignment]
        stream.set_epoch(epoch)
        self.next_epoch = epoch + 1
        skip = self._skip["batches"] if self._skip and self._skip["epoch"] == epoch else 0
        self._skip = None
        self.position = {"epoch": epoch, "batches": skip}
        batches = super().__iter__()
        return itertools.islice(batches, skip, None) if skip else batches


def make_loader(
    shards: str | Path | ShardSet,
    split: str,
    *,
    batch_size: int,
    window: int | None = None,
    max_frames: int | None = None,
    epoch_fn: Callable[[], int | None] | None = None,
    pin_memory: bool = False,
    **stream_options: Any,
) -> ShardLoader:
    """The streaming loader of one split (windows when `window` is set, whole motions otherwise);
    `stream_options` are ShardStream's (seed, shuffle, num_workers, rank, ...)."""
    shard_set = shards if isinstance(shards, ShardSet) else ShardSet(shards)
    stream = ShardStream(
        shard_set, split, ExampleSpec(window=window, max_frames=max_frames), batch_size, **stream_options
    )
    return ShardLoader(stream, epoch_fn=epoch_fn, pin_memory=pin_memory)


def split_seed(seed: int, split: str) -> int:
    """A per-split seed, so train and val streams are not the same random sequence."""
    return (seed * 1_000_003 + zlib.crc32(split.encode())) % (2**31)
