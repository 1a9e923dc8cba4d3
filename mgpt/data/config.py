"""Data settings: where the shards are and how batches are cut from them."""

from __future__ import annotations

import os
from dataclasses import dataclass

from mgpt.motion.skeleton import HUMANML3D

# Most loader workers the automatic count gives a process: the shard loaders decode about 10 K
# samples/s per worker on one core (docs/performance.md), more than one GPU's step consumes at
# the tokenizer's 9.5 K windows/s (docs/scaling.md), so a few workers feed a GPU; more only add
# memory (each worker holds its own copy of the dataset's Python state, the LM stages' token
# items) and start-up time (every worker starts before the first batch).
MAX_AUTO_WORKERS = 4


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
    # Loader worker processes per training process; None = automatic (`loader_workers`).
    num_workers: int | None = None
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
    # LM stages: read the train examples in pools of this many micro-batches, sort each pool by
    # length and cut it into batches again, so a batch pads its rows to similar lengths (1 = off;
    # mgpt.data.length_pool).
    length_pool_batches: int = 1


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask: what a job scheduler or taskset grants)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity call on this platform
        return os.cpu_count() or 1


def loader_workers(configured: int | None, processes_per_node: int = 1, cpus: int | None = None) -> int:
    """The loader workers of each training process: `configured` when set, else automatic.

    Automatic: no workers when a training process has at most 2 CPUs, else half of its share, at
    most MAX_AUTO_WORKERS. On 2 cores a worker competes with the training step for the same CPUs
    and every batch is handed between processes: each stage loader measured slower with workers
    than without (benchmarks/bench_loader.py, docs/performance.md). Half the share leaves the
    other half to the training process (its intra-op threads, the thread that drives a GPU).
    `processes_per_node`: training processes sharing the machine (devices per node), which split
    its CPUs between them."""
    if configured is not None:
        workers = int(configured)
        if workers < 0:
            raise ValueError(f"data.num_workers must be >= 0 or null (automatic), got {configured}")
        return workers
    share = (usable_cpus() if cpus is None else cpus) // max(1, processes_per_node)
    return 0 if share <= 2 else min(MAX_AUTO_WORKERS, share // 2)
