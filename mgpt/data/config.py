"""Data settings: where the shards are and how batches are cut from them."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class DataConfig:
    # Folder holding manifest.json and the split folders of shards (motion, token or pair shards).
    shards: str = "${oc.env:MGPT_DATA,data/procedural/shards}"
    train_split: str = "train"
    val_split: str = "val"
    test_split: str = "test"
    batch_size: int = 32  # per device; see mgpt/train for the global-batch rule
    num_workers: int = 2
    # Random windows of this many frames (tokenizer stage); None = whole motions.
    window: int | None = None
    min_frames: int = 40
    max_frames: int = 196
    shuffle_buffer: int = 1000
    # Restrict instruction data to these tasks (None = all of the protocol).
    tasks: list[str] | None = None
