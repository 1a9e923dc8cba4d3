"""Train batches of similar lengths: pools of micro-batches read from the stream, sorted by length,
cut into micro-batches again and handed out in a shuffled order.

Why: a batch is padded to its longest row, and the LM stages mix short and long sources and
targets (a caption with a motion answer, a motion with a caption answer). On the real-mocap
token shards at batch 32, 53 % of the source and 60 % of the target positions of an instruction
batch were padding, and the T5 step pays for every one of them (benchmarks/bench_length_pool.py
measures the steps with and without pools).

Why not transformers' `LengthGroupedSampler`: it needs every sample's length before the epoch,
and our LM examples are drawn when they are built (the task, template and caption of an
instruction example come from (seed, epoch, index)), from an endless stream whose position is one
global number. So here the loader's workers build a whole pool of examples, and the main process
sorts and collates it.

Loss weights: a stage whose loss is a mean over a batch's target tokens would, with pools, give
the tokens of a batch of short targets more weight than those of a batch of long ones (with mixed
batches every token weighs about the same). So with `LengthPooling.loss_tokens`, every batch of a
pool carries `loss_tokens`, the pool's target tokens divided by its batches, for the stage to
divide its summed loss by: every token of a pool then weighs the same, as in a mixed batch. (On
the real-mocap data this measured no different from dividing by each batch's own tokens: the
pre-training's validation loss was 1.9550 against 1.9554 at 1,600 steps, both above the 1.81 to
1.87 of runs without pools; instruction tuning did not carry that gap, docs/real-mocap.md.)

Resume: pools are aligned to the global stream. Pool j holds the positions [j S, (j + 1) S) with
S = pool batches x micro-batch x world size, each rank its every W-th position as before; its
micro-batches come out in a permutation drawn from (seed, j). A run resumed at position c rebuilds
pool floor(c / S) and skips the micro-batches of it already trained on, so with the same world size
and micro-batch it trains on exactly the batches of an uninterrupted run. After a change of
either, the first pool after the resume can repeat or miss up to one pool of samples.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from mgpt.data.sampler import EpochTaggedSampler

_ORDER_SALT = 0x5EED_B47C  # keeps the batch order's random stream apart from the examples' draws
LOSS_TOKENS = "loss_tokens"


@dataclass(frozen=True)
class LengthPooling:
    """How a stage's examples are pooled: `key(example)` is sorted by; `loss_tokens(example)`, when
    given, counts the example's tokens in the loss (batches then carry LOSS_TOKENS)."""

    key: Callable[[Any], Any]
    loss_tokens: Callable[[Any], int] | None = None


class LengthPooledLoader:
    """An endless train loader of micro-batches whose rows have similar lengths.

    `sampler` is the stage's position in the stream (advanced by the DataPosition callback as for a
    plain loader); `pooling` says what is sorted by; `loader_options` go to the DataLoader that
    builds the pools (workers, pin_memory, generator). With `pooling.loss_tokens` the collated
    batches must be dicts (they get LOSS_TOKENS)."""

    def __init__(
        self,
        dataset: Dataset,
        sampler: EpochTaggedSampler,
        micro_batch: int,
        pool_batches: int,
        pooling: LengthPooling,
        collate_fn: Callable[[list[Any]], Any],
        seed: int,
        **loader_options: Any,
    ) -> None:
        if pool_batches < 2:
            raise ValueError(f"a length pool needs at least 2 batches, got {pool_batches}")
        self.dataset, self.sampler = dataset, sampler
        self.micro_batch, self.pool_batches = micro_batch, pool_batches
        self.pooling, self.collate_fn, self.seed = pooling, collate_fn, seed
        self.loader_options = loader_options

    def batch_order(self, pool: int) -> np.ndarray:
        """The order in which pool `pool` hands out its micro-batches (shortest first = 0)."""
        return np.random.default_rng([self.seed, _ORDER_SALT, pool]).permutation(self.pool_batches)

    def __iter__(self) -> Iterator[Any]:
        stride = self.micro_batch * self.sampler.world_size  # global positions per micro-batch
        pool_size = self.pool_batches * stride
        pool, into = divmod(self.sampler.consumed, pool_size)
        skip = into // stride
        pools = DataLoader(
            self.dataset,
            batch_size=self.pool_batches * self.micro_batch,
            sampler=self.sampler.keys_from(pool * pool_size),  # read once: one DataLoader per __iter__
            collate_fn=list,
            **self.loader_options,
        )
        for examples in pools:
            # Stable: rows of one length keep their stream order, so the batches are reproducible.
            by_length = sorted(range(len(examples)), key=lambda i: self.pooling.key(examples[i]))
            count = self.pooling.loss_tokens
            per_batch = sum(map(count, examples)) / self.pool_batches if count is not None else None
            for b in self.batch_order(pool)[skip:]:
                rows = by_length[b * self.micro_batch : (b + 1) * self.micro_batch]
                batch = self.collate_fn([examples[i] for i in rows])
                if per_batch is not None:
                    batch[LOSS_TOKENS] = torch.tensor(float(per_batch))
                yield batch
            pool, skip = pool + 1, 0
