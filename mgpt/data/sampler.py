"""A distributed sampler whose position is one global number, so resume works on any world size.

The stream is endless: epoch e is a permutation of all indices drawn from (seed, e); the global
stream is the concatenation of those permutations, and global batch b takes positions
[b * global_batch, (b + 1) * global_batch), of which rank r reads every world_size-th item
starting at r. The state to save is `consumed` (samples taken from the global stream), identical on
every rank; a checkpoint written on N ranks resumes on M ranks at the same point of the stream
(only the assignment of samples to ranks inside later batches changes).

Why our own instead of torchdata's StatefulDistributedSampler: that one keeps a per-rank position
and a per-epoch length, so a run cannot change its world size on resume, and step-based training
(no epochs) would need the epoch-end special case noted in docs/environment-notes.md.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
from torch.utils.data import Sampler


class ResumableDistributedSampler(Sampler[int]):
    def __init__(
        self, num_samples: int, rank: int = 0, world_size: int = 1, seed: int = 0, shuffle: bool = True
    ) -> None:
        if num_samples <= 0:
            raise ValueError("ResumableDistributedSampler needs at least one sample")
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} is outside world size {world_size}")
        self.num_samples = num_samples
        self.rank = rank
        self.world_size = world_size
        self.seed = seed
        self.shuffle = shuffle
        self.consumed = 0  # samples of the global stream already handed out, all ranks together

    def _epoch_order(self, epoch: int) -> np.ndarray:
        if not self.shuffle:
            return np.arange(self.num_samples)
        return np.random.default_rng((self.seed, epoch)).permutation(self.num_samples)

    def __iter__(self) -> Iterator[int]:
        return (index for index, _ in self.keys())

    def keys(self, start: int | None = None) -> Iterator[tuple[int, int]]:
        """(index, epoch) of this rank's items: positions rank, rank + W, rank + 2W, ... of the
        global stream, starting after `consumed` (or after `start` samples, leaving the recorded
        position alone)."""
        start = self.consumed if start is None else start
        first = start + ((self.rank - start) % self.world_size)
        epoch, offset = divmod(first, self.num_samples)
        order = self._epoch_order(epoch)
        while True:
            while offset < self.num_samples:
                yield int(order[offset]), epoch
                offset += self.world_size
            epoch += 1
            offset -= self.num_samples
            order = self._epoch_order(epoch)

    def advance(self, samples: int) -> None:
        """Record that `samples` more samples of the global stream were consumed (all ranks)."""
        self.consumed += samples

    def state_dict(self) -> dict[str, int]:
        return {"consumed": self.consumed, "seed": self.seed, "num_samples": self.num_samples}

    def load_state_dict(self, state: dict[str, int]) -> None:
        if state["num_samples"] != self.num_samples or state["seed"] != self.seed:
            raise ValueError(
                "the checkpoint's data stream was made for a different dataset or seed "
                f"({state['num_samples']} samples, seed {state['seed']}; now {self.num_samples}, seed {self.seed})"
            )
        self.consumed = int(state["consumed"])


class StridedSampler(Sampler[int]):
    """Validation split over ranks: indices rank, rank + world, ... of range(n), each item on
    exactly one rank, in order (metrics are summed or gathered across ranks, so shares may differ)."""

    def __init__(self, n: int, rank: int, world: int) -> None:
        if n < world:
            # Lightning refuses a rank without validation batches (and the other ranks then die in
            # a collective); say what to change instead.
            raise ValueError(
                f"the validation split has {n} samples, fewer than the {world} ranks; use a larger "
                "validation split (data.val_split) or fewer devices"
            )
        self.indices = list(range(rank, n, world))

    def __iter__(self) -> Iterator[int]:
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


class EpochTaggedSampler(Sampler):
    """Yields `(index, epoch)` for the items of a ResumableDistributedSampler, so a dataset can
    draw an item's randomness from (seed, epoch, index) alone: the same for any worker count,
    world size or resume point, new on every pass. Position and state stay the inner sampler's
    (the DataPosition callback advances it through this wrapper).
    """

    def __init__(self, inner: ResumableDistributedSampler) -> None:
        self.inner = inner

    def __iter__(self) -> Iterator[tuple[int, int]]:
        return self.inner.keys()

    def keys_from(self, start: int) -> Iterator[tuple[int, int]]:
        """This rank's keys from global position `start` on, without moving the recorded position."""
        return self.inner.keys(start)

    @property
    def consumed(self) -> int:
        return self.inner.consumed

    @property
    def world_size(self) -> int:
        return self.inner.world_size

    def advance(self, samples: int) -> None:
        self.inner.advance(samples)

    def state_dict(self) -> dict[str, int]:
        return self.inner.state_dict()

    def load_state_dict(self, state: dict[str, int]) -> None:
        self.inner.load_state_dict(state)


def split_key(key: Any) -> tuple[int, int]:
    """(index, epoch) of a dataset key; a bare index (a plain sampler, a test) is epoch 0."""
    if isinstance(key, (tuple, list)):
        return int(key[0]), int(key[1])
    return int(key), 0


def example_rng(seed: int, epoch: int, index: int, salt: int = 0) -> np.random.Generator:
    return np.random.default_rng([seed, salt, epoch, index])


def choice_cdf(p: np.ndarray) -> np.ndarray:
    """The cumulative table `Generator.choice(len(p), p=p)` draws from (normalised by its last
    entry, as numpy normalises it)."""
    cdf = np.cumsum(p)
    return cdf / cdf[-1]


def choice_from_cdf(rng: np.random.Generator, cdf: np.ndarray) -> int:
    """The index `rng.choice(len(p), p=p)` draws, leaving `rng` in the same state: numpy's draw is
    one `rng.random()` looked up in the cdf. Without choice's checks of `p` on every call (38 us
    against 4 us here), which the LM datasets would pay per example; tests/test_lm_fast_paths.py
    checks the draws against rng.choice."""
    return int(cdf.searchsorted(rng.random(), side="right"))
