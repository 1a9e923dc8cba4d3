"""The one LightningDataModule of every stage: a resumable train loader, a validation loader split
over ranks.

Train data is a map-style dataset read through the endless `ResumableDistributedSampler`, each
item keyed `(index, epoch)` (`EpochTaggedSampler`), so a draw depends on (seed, epoch, index) only;
or, for a shard set streamed from URLs, a factory of a streaming `ShardLoader` (mgpt.data.loader),
whose position is (epoch, batches). Either position goes into the checkpoint: Lightning saves
`state_dict()` and calls `load_state_dict` on resume before it builds the train loader, and the
DataPosition callback (mgpt.train.callbacks) advances it after every batch.

With `data.length_pool_batches` > 1 (the LM stages), the map-style train data is read in pools of
that many micro-batches, each pool sorted by the examples' lengths before it is cut into batches
(`LengthPooledLoader`, mgpt.data.length_pool); the position stays the sampler's.

Validation data is a map-style dataset read in order, rank r taking items r, r + W, ...
(`StridedSampler`), or none.
Run the Trainer with ``use_distributed_sampler=False``: the samplers split the data themselves.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset

from mgpt.data.config import DataConfig, loader_workers
from mgpt.data.length_pool import LengthPooledLoader, LengthPooling
from mgpt.data.remote import is_remote
from mgpt.data.sampler import EpochTaggedSampler, ResumableDistributedSampler, StridedSampler
from mgpt.devices import rank_world

# (batch_size=, rank=, world_size=, epoch_fn=, num_workers=) -> a DataLoader with advance/state_dict/load_state_dict
StreamFactory = Callable[..., DataLoader]


def resolve_path(value: str) -> Path | str:
    """`data.shards` as a Path, or the string itself for a shard-set URL (mgpt.data.remote)."""
    return str(value) if is_remote(str(value)) else Path(value)


class FixedExamples(Dataset):
    """A list of keys and the function that turns a key into an example (validation sets)."""

    def __init__(self, keys: Sequence[Any], make: Callable[[Any], Any]) -> None:
        if not keys:
            raise ValueError("a validation set needs at least one example")
        self.keys = list(keys)
        self.make = make

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int) -> Any:
        return self.make(self.keys[i])


class StageDataModule(L.LightningDataModule):
    def __init__(
        self,
        cfg: DataConfig,
        train: Dataset | StreamFactory,
        val: Dataset | None,
        collate_fn: Callable[[list[Any]], Any],
        pooling: LengthPooling | None = None,
    ) -> None:
        """`pooling`: how `data.length_pool_batches` pools the train examples by length (None: this
        stage's examples cannot be pooled)."""
        super().__init__()
        self.cfg, self.train_set, self.val_set, self.collate_fn = cfg, train, val, collate_fn
        self.pooling = pooling
        pool = int(cfg.length_pool_batches)
        if pool < 1:
            raise ValueError(f"data.length_pool_batches must be >= 1 (1 = no pools), got {pool}")
        if pool > 1 and (pooling is None or callable(train)):
            kind = "a streamed shard set" if callable(train) else "this stage's examples"
            raise ValueError(
                f"data.length_pool_batches={pool}: {kind} cannot be pooled by length (the LM stages "
                "can, from token shards); set it to 1"
            )
        self._restored_position: dict[str, int] | None = None
        self._position: Any = None  # the train loader's sampler, or the streaming loader itself

    @property
    def micro_batch(self) -> int:
        return int(self.cfg.micro_batch_size or self.cfg.batch_size)

    @property
    def num_workers(self) -> int:
        """data.num_workers, or the automatic count for this machine and its training processes."""
        per_node = int(self.trainer.num_devices) if self.trainer is not None else 1
        return loader_workers(self.cfg.num_workers, per_node)

    def _current_epoch(self) -> int:
        return int(self.trainer.current_epoch) if self.trainer is not None else 0

    def _loader(self, dataset: Dataset, **kwargs: Any) -> DataLoader:
        return DataLoader(
            dataset,
            batch_size=self.micro_batch,
            num_workers=self.num_workers,
            collate_fn=self.collate_fn,
            pin_memory=bool(self.cfg.pin_memory),
            **kwargs,
        )

    def train_dataloader(self) -> DataLoader:
        rank, world = rank_world(self.trainer)
        if callable(self.train_set):  # a StreamFactory (a dataset is indexed, not called)
            loader = position = self.train_set(
                batch_size=self.micro_batch,
                rank=rank,
                world_size=world,
                epoch_fn=self._current_epoch,
                num_workers=self.num_workers,
            )
        else:
            seed = int(self.cfg.seed)
            position = EpochTaggedSampler(ResumableDistributedSampler(len(self.train_set), rank, world, seed))
            generator = torch.Generator().manual_seed(seed)
            if int(self.cfg.length_pool_batches) > 1:
                loader = LengthPooledLoader(
                    self.train_set,
                    position,
                    self.micro_batch,
                    int(self.cfg.length_pool_batches),
                    self.pooling,
                    self.collate_fn,
                    seed,
                    num_workers=self.num_workers,
                    pin_memory=bool(self.cfg.pin_memory),
                    generator=generator,
                )
            else:
                loader = self._loader(self.train_set, sampler=position, generator=generator)
        if self._restored_position is not None:
            if set(self._restored_position) != set(position.state_dict()):
                raise ValueError(
                    f"the checkpoint's data position {sorted(self._restored_position)} is not one of "
                    f"this data ({sorted(position.state_dict())}): resume from the data.shards kind "
                    "(folder or URL) the run started with"
                )
            position.load_state_dict(self._restored_position)
        self._position = position
        return loader

    def val_dataloader(self) -> DataLoader | list:
        if self.val_set is None:
            return []
        rank, world = rank_world(self.trainer)
        return self._loader(self.val_set, sampler=StridedSampler(len(self.val_set), rank, world))

    def state_dict(self) -> dict[str, int]:
        if self._position is not None:
            return self._position.state_dict()
        return dict(self._restored_position or {})

    def load_state_dict(self, state_dict: dict[str, int]) -> None:
        self._restored_position = dict(state_dict) if state_dict else None
