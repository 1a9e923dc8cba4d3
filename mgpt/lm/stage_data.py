"""What the two LM stages share on the data side: keyed example sets, the epoch-tagging sampler,
collation with task names, and the LightningDataModule.

Randomness of an example (span positions, template, caption) comes from a generator seeded by
(seed, epoch, index) only, so an example is the same whatever the worker count, world size or
resume point, and the next pass over the data draws new spans and templates. The epoch is the
pass of the endless resumable sampler that the index belongs to; `EpochTaggedSampler` hands it to
the dataset as the key `(index, epoch)`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from mgpt.data.sampler import ResumableDataModule, ResumableDistributedSampler
from mgpt.lm.examples import Seq2SeqExample, collate


class EpochTaggedSampler(Sampler):
    """Yields `(index, epoch)` for the items of a ResumableDistributedSampler.

    That sampler's stream is the concatenation of per-epoch permutations, and the rank reads
    positions first, first + W, ... (W = world size) from the current global position, so the
    epoch of the k-th item is (first + k * W) // num_samples. Position and state stay the inner
    sampler's (the DataPosition callback advances it through this wrapper).
    """

    def __init__(self, inner: ResumableDistributedSampler) -> None:
        self.inner = inner

    def __iter__(self) -> Iterator[tuple[int, int]]:
        s = self.inner
        first = s.consumed + ((s.rank - s.consumed) % s.world_size)
        for k, index in enumerate(s):
            yield index, (first + k * s.world_size) // s.num_samples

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


class FixedExamples(Dataset):
    """A list of keys and the function that turns a key into an example (validation sets)."""

    def __init__(self, keys: Sequence[Any], make: Callable[[Any], Seq2SeqExample]) -> None:
        if not keys:
            raise ValueError("a validation set needs at least one example")
        self.keys = list(keys)
        self.make = make

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int) -> Seq2SeqExample:
        return self.make(self.keys[i])


def collate_with_tasks(examples: Sequence[Seq2SeqExample], pad_id: int) -> dict[str, Any]:
    batch: dict[str, Any] = collate(examples, pad_id)
    batch["task"] = [e.task for e in examples]
    return batch


class LMDataModule(ResumableDataModule, L.LightningDataModule):
    """Train loader: endless, resumable, keyed by (index, epoch). Val loader: a fixed order."""

    def __init__(self, train_set: Dataset, val_set: Dataset | None, batch_size: int, pad_id: int, *,
                 seed: int = 0, num_workers: int = 0, pin_memory: bool = False) -> None:
        super().__init__()
        self.train_set, self.val_set = train_set, val_set
        self.batch_size, self.seed = batch_size, seed
        self.num_workers, self.pin_memory = num_workers, pin_memory
        self.collate_fn = functools.partial(collate_with_tasks, pad_id=pad_id)

    def _loader(self, dataset: Dataset, **kwargs: Any) -> DataLoader:
        return DataLoader(dataset, batch_size=self.batch_size, num_workers=self.num_workers,
                          pin_memory=self.pin_memory, collate_fn=self.collate_fn,
                          persistent_workers=False, **kwargs)

    def train_dataloader(self) -> DataLoader:
        sampler = EpochTaggedSampler(self.train_sampler(len(self.train_set), self.seed))
        return self._loader(self.train_set, sampler=sampler, generator=torch.Generator().manual_seed(self.seed))

    def val_dataloader(self) -> DataLoader | list:
        if self.val_set is None:
            return []
        trainer = getattr(self, "trainer", None)
        rank, world = (trainer.global_rank, trainer.world_size) if trainer is not None else (0, 1)
        # Each rank evaluates every world-th example; the module sums losses and token counts over
        # ranks, so uneven shares need no padding and nothing is counted twice.
        return self._loader(self.val_set, sampler=list(range(rank, len(self.val_set), world)))
