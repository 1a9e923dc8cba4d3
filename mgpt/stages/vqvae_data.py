"""Data of the tokenizer stage: resumable random windows for training, whole motions for validation.

Training reads the motion shards as a map-style dataset (`ShardIndexDataset`: a sample is read,
checked and decoded whole on its first read in a process; later reads view the window's frames
in the shard's memory map) through the stage DataModule (mgpt.data.datamodule), every item keyed
`(index, epoch)`. The window of a draw starts at a hash of (seed, epoch, index) only, so a resumed
run, any worker count and any world size give the same window for the same draw, and each new
pass over the data draws new windows.

Validation takes every motion of the split whole (up to `max_frames`, cut from the start, so the
set is the same at every validation), rank r reading motions r, r + W, ... Nothing in validation
is a collective per batch, so ranks may hold different counts; the metrics are reduced at the end.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from torch.utils.data import Dataset

from mgpt.data.config import DataConfig
from mgpt.data.datamodule import StageDataModule
from mgpt.data.loader import ShardSet, make_loader, split_seed
from mgpt.data.motion_batch import ExampleSpec, collate_examples, float32_stats, keyed_bits
from mgpt.data.random_access import ShardIndexDataset
from mgpt.data.sampler import split_key


class TokenizerDataError(ValueError):
    """The shard set cannot feed the tokenizer stage (no window, empty split, ...)."""


def _example(sample_id: str, features: np.ndarray) -> dict[str, Any]:
    """An item in the form `collate_examples` pads into a batch (and normalises: the loaders
    below pass the shard set's statistics to it, so normalising is one operation per batch)."""
    return {"id": sample_id, "features": features, "caption": "", "tokens": [], "repeat": False}


def window_start(seed: int, epoch: int, index: int, starts: int) -> int:
    """The first frame of draw (seed, epoch, index)'s window, one of `starts` (the modulo bias is
    below starts / 2**64)."""
    return keyed_bits(seed, epoch, index) % starts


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

        def cut(frames: int) -> tuple[int, int]:
            if frames <= self.window:
                return 0, frames
            start = window_start(self.seed, epoch, index, frames - self.window + 1)
            return start, start + self.window

        return _example(*self.shards.motion_frames(index, cut))


class WholeMotionDataset(Dataset):
    """Every motion of a split, un-normalised, its first `max_frames` frames (all when None)."""

    def __init__(self, shards: ShardIndexDataset, max_frames: int | None) -> None:
        self.shards, self.max_frames = shards, max_frames

    def __len__(self) -> int:
        return len(self.shards)

    def __getitem__(self, index: int) -> dict[str, Any]:
        return _example(*self.shards.motion_frames(int(index), self._cut))

    def _cut(self, frames: int) -> tuple[int, int]:
        return 0, min(frames, self.max_frames) if self.max_frames else frames


def _index(shard_set: ShardSet, split: str) -> ShardIndexDataset:
    view = ShardIndexDataset(shard_set, split, ExampleSpec(), normalize=False)
    if len(view) == 0:
        raise TokenizerDataError(f"split {split!r} of {shard_set.root} holds no motions")
    return view


def tokenizer_datamodule(cfg: DataConfig, shard_set: ShardSet) -> StageDataModule:
    """Windows for training and whole motions for validation. From a URL the training windows are
    streamed (mgpt.data.loader) and the validation split is read whole into memory (mgpt.data.random_access)."""
    if not cfg.window:
        raise TokenizerDataError("the tokenizer stage trains on windows: set data.window (64 in stage=vqvae)")
    # Pads and normalises a batch in float32, as Normalizer.normalize does on float32 input.
    collate = functools.partial(collate_examples, stats=float32_stats(shard_set.normalizer()))
    if shard_set.remote:
        train: Any = functools.partial(
            make_loader,
            shard_set,
            cfg.train_split,
            window=cfg.window,
            seed=split_seed(cfg.seed, cfg.train_split),
            shuffle_buffer=cfg.shuffle_buffer,
            pin_memory=cfg.pin_memory,
        )
        val_view = _index(shard_set, cfg.val_split)
    else:
        train_view = _index(shard_set, cfg.train_split)
        train = WindowDataset(train_view, cfg.window, cfg.seed)
        # One view serves both when validation reads the training split: its indexes are read once.
        val_view = train_view if cfg.val_split == cfg.train_split else _index(shard_set, cfg.val_split)
    return StageDataModule(cfg, train, WholeMotionDataset(val_view, cfg.max_frames), collate)
