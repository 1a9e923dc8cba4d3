"""Data settings: where the shards are and how batches are cut from them."""

from __future__ import annotations

from dataclasses import dataclass

from mgpt.motion.skeleton import HUMANML3D


@dataclass
class DataConfig:
    # Folder holding manifest.json and the split folders of shards (motion, token or pair shards).
    shards: str = "data/procedural/shards"
    train_split: str = "train"
    val_split: str = "val"
    test_split: str = "test"
    # By default the GLOBAL batch size (all devices and accumulation steps together), which stays
    # the same when the number of GPUs changes; with batch_per_device it is one device's share
    # and the global batch grows with the GPUs (the LM stages' paper recipes, as the paper's code
    # counts it). mgpt.train.batching derives the micro-batch and the accumulation from it.
    batch_size: int = 32
    batch_per_device: bool = False
    # Set by mgpt.train at run time from batch_size and the world size; leave unset.
    micro_batch_size: int | None = None
    num_workers: int = 2
    # Random windows of this many frames (tokenizer stage); None = whole motions.
    window: int | None = None
    max_frames: int = HUMANML3D.max_frames
    # Samples each reader holds to shuffle a streamed shard set (data.shards a URL; tokenizer stage).
    shuffle_buffer: int = 1000
    # Seed of sample order, window starts and caption picks (with the epoch).
    seed: int = 0
    pin_memory: bool = False
    # Restrict instruction data to these tasks (None = all of the protocol).
    tasks: list[str] | None = None
