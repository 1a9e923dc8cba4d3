"""Data of the tokenizer stage: resumable random windows for training, whole motions for validation.

Training reads the motion shards as a map-style dataset (`ShardIndexDataset`, one ranged read per
sample) through the endless `ResumableDistributedSampler`, wrapped so that every item arrives as
the key `(index, epoch)`. The window of a draw is cut with a generator seeded by
(seed, epoch, index) only, so a resumed run, any worker count and any world size give the same
window for the same draw, and each new pass over the data draws new windows.

Validation takes every motion of the split whole (up to `max_frames`, cut from the start, so the
set is the same at every validation), rank r reading motions r, r + W, ... Nothing in validation
is a collective per batch, so ranks may hold different counts; the metrics are reduced at the end.
"""

from __future__ import annotations

import functools
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from mgpt.data.config import DataConfig
from mgpt.data.datamodule import resolve_path
from mgpt.data.loader import ShardLoader, ShardSet, make_loader, split_seed
from mgpt.data.motion_batch import ExampleSpec, collate_examples, float32_stats
from mgpt.data.random_access import ShardIndexDataset
from mgpt.data.sampler import ResumableDataModule, StridedSampler
from mgpt.data.schema import decode_motion_sample
from mgpt.lm.stage_data import EpochTaggedSampler, split_key
from mgpt.stages.vqvae_stream import StreamedWholeMotions


class TokenizerDataError(ValueError):
    """The shard set cannot feed the tokenizer stage (no window, empty split, ...)."""


def _example(sample_id: str, features: np.ndarray) -> dict[str, Any]:
    """An item in the form `collate_examples` pads into a batch (and normalises: the loaders
    below pass the shard set's statistics to it, so normalising is one operation per batch)."""
    return {"id": sample_id, "features": features, "caption": "", "tokens": [], "repeat": False}


class WindowDataset(Dataset):
    """Random windows of `window` frames, un-normalised float32 views; keyed by `(index, epoch)`
    or a bare index. A motion shorter than the window comes whole (the batch mask marks its
    padding)."""

    def __init__(self, shards: ShardIndexDataset, window: int, seed: int) -> None:
        self.shards, self.window, self.seed = shards, window, seed

    def __len__(self) -> int:
        return len(self.shards)

    def __getitem__(self, key: Any) -> dict[str, Any]:
        index, epoch = split_key(key)
        sample = decode_motion_sample(self.shards.raw(index), captions=False)
        feats = sample.features
        if feats.shape[0] > self.window:
            start = int(np.random.default_rng([self.seed, epoch, index]).integers(0, feats.shape[0] - self.window + 1))
            feats = feats[start : start + self.window]
        return _example(sample.meta.id, feats)


class WholeMotionDataset(Dataset):
    """Every motion of a split, un-normalised, its first `max_frames` frames (all when None)."""

    def __init__(self, shards: ShardIndexDataset, max_frames: int | None) -> None:
        self.shards, self.max_frames = shards, max_frames

    def __len__(self) -> int:
        return len(self.shards)

    def __getitem__(self, index: int) -> dict[str, Any]:
        sample = decode_motion_sample(self.shards.raw(int(index)), captions=False)
        feats = sample.features[: self.max_frames] if self.max_frames else sample.features
        return _example(sample.meta.id, feats)


class TokenizerDataModule(ResumableDataModule, L.LightningDataModule):
    def __init__(self, cfg: DataConfig) -> None:
        super().__init__()
        if not cfg.window:
            raise TokenizerDataError("the tokenizer stage trains on windows: set data.window (64 in stage=vqvae)")
        self.cfg = cfg
        self.shard_set = ShardSet(resolve_path(cfg.shards))
        self.normalizer = self.shard_set.normalizer()
        # Pads and normalises a batch in float32, as Normalizer.normalize does on float32 input.
        self.collate = functools.partial(collate_examples, stats=float32_stats(self.normalizer))
        self._train: WindowDataset | None = None
        self._val: WholeMotionDataset | None = None
        self._stream_loader: ShardLoader | None = None
        self._restored_stream: dict[str, int] | None = None

    @property
    def feature_dim(self) -> int:
        return int(self.shard_set.manifest["feature_dim"])

    @property
    def skeleton(self) -> str:
        return str(self.shard_set.manifest.get("skeleton") or "humanml3d")

    @property
    def micro_batch(self) -> int:
        return int(self.cfg.micro_batch_size or self.cfg.batch_size)

    def _index(self, split: str) -> ShardIndexDataset:
        view = ShardIndexDataset(self.shard_set, split, ExampleSpec(), normalize=False)
        if len(view) == 0:
            raise TokenizerDataError(f"split {split!r} of {self.shard_set.root} holds no motions")
        return view

    def setup(self, stage: str | None = None) -> None:
        if self.shard_set.remote:
            return  # streamed: the loaders read the shards themselves
        if self._train is None:
            self._train = WindowDataset(self._index(self.cfg.train_split), self.cfg.window, self.cfg.seed)
            self._val = WholeMotionDataset(self._index(self.cfg.val_split), self.cfg.max_frames)

    def _rank_world(self) -> tuple[int, int]:
        trainer = getattr(self, "trainer", None)
        return (trainer.global_rank, trainer.world_size) if trainer is not None else (0, 1)

    def _current_epoch(self) -> int:
        trainer = getattr(self, "trainer", None)
        return int(trainer.current_epoch) if trainer is not None else 0

    def _stream_train(self) -> ShardLoader:
        rank, world = self._rank_world()
        cfg = self.cfg
        loader = make_loader(self.shard_set, cfg.train_split, batch_size=self.micro_batch, window=cfg.window,
                             seed=split_seed(cfg.seed, cfg.train_split), shuffle=True, shuffle_buffer=cfg.shuffle_buffer,
                             num_workers=cfg.num_workers, rank=rank, world_size=world, epoch_fn=self._current_epoch,
                             pin_memory=cfg.pin_memory)  # fmt: skip
        if self._restored_stream is not None:
            loader.load_state_dict(self._restored_stream)
        self._stream_loader = loader
        return loader

    def state_dict(self) -> dict[str, Any]:
        if not self.shard_set.remote:
            return super().state_dict()
        if self._stream_loader is not None:
            return {"stream": self._stream_loader.state_dict()}
        return {"stream": self._restored_stream} if self._restored_stream else {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        if not self.shard_set.remote:
            return super().load_state_dict(state_dict)
        self._restored_stream = dict(state_dict["stream"]) if state_dict.get("stream") else None

    def train_dataloader(self) -> DataLoader:
        if self.shard_set.remote:
            return self._stream_train()
        self.setup()
        sampler = EpochTaggedSampler(self.train_sampler(len(self._train), self.cfg.seed))
        return DataLoader(self._train, batch_size=self.micro_batch, sampler=sampler, num_workers=self.cfg.num_workers,
                          collate_fn=self.collate, pin_memory=self.cfg.pin_memory, drop_last=False,
                          generator=torch.Generator().manual_seed(self.cfg.seed))

    def val_dataloader(self) -> DataLoader:
        rank, world = self._rank_world()
        if self.shard_set.remote:
            whole = StreamedWholeMotions(self.shard_set, self.cfg.val_split, self.normalizer, self.cfg.max_frames,
                                         rank, world)  # fmt: skip
            return DataLoader(whole, batch_size=self.micro_batch, num_workers=self.cfg.num_workers,
                              collate_fn=collate_examples, pin_memory=self.cfg.pin_memory)  # fmt: skip
        self.setup()
        return DataLoader(self._val, batch_size=self.micro_batch, sampler=StridedSampler(len(self._val), rank, world),
                          num_workers=self.cfg.num_workers, collate_fn=self.collate, pin_memory=self.cfg.pin_memory)
