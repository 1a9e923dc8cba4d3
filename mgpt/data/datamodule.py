"""LightningDataModule over a motion shard set: random windows (tokenizer) or whole motions.

    dm = MotionDataModule(DataConfig(shards="data/humanml3d/shards", window=64))
    trainer.fit(model, datamodule=dm)

Loaders are ShardLoaders (mgpt/data/loader.py): every rank yields the same number of batches, the
train loader's epoch follows ``trainer.current_epoch`` (so a resumed run continues the same
sequence of epochs), val/test loaders read in a fixed order. Run the Trainer with
``use_distributed_sampler=False`` (the loaders split the data across ranks themselves).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
from omegaconf import OmegaConf

from mgpt.data.config import DataConfig
from mgpt.data.remote import is_remote
from mgpt.data.loader import ShardLoader, ShardSet, make_loader, split_seed
from mgpt.motion.normalizer import Normalizer


def resolve_path(value: str) -> Any:
    """A config path with its interpolations (e.g. ``${oc.env:MGPT_DATA,...}``) resolved: a Path,
    or the string itself for a shard-set URL (mgpt.data.remote)."""
    resolved = str(OmegaConf.create({"path": value}).path) if "${" in value else str(value)
    return resolved if is_remote(resolved) else Path(resolved)


class MotionDataModule(L.LightningDataModule):
    def __init__(self, cfg: DataConfig | None = None, rank: int | None = None, world_size: int | None = None) -> None:
        super().__init__()
        self.cfg = cfg or DataConfig()
        self.rank, self.world_size = rank, world_size  # None: from torch.distributed / the environment
        self._shard_set: ShardSet | None = None

    @property
    def shard_set(self) -> ShardSet:
        if self._shard_set is None:
            self._shard_set = ShardSet(resolve_path(self.cfg.shards))
        return self._shard_set

    @property
    def normalizer(self) -> Normalizer:
        """The statistics the batches are normalised with (for de-normalising model output)."""
        return self.shard_set.normalizer()

    @property
    def feature_dim(self) -> int:
        return int(self.shard_set.manifest["feature_dim"])

    def setup(self, stage: str | None = None) -> None:
        _ = self.shard_set  # fail early, with the manifest error, before any loader is built

    def _current_epoch(self) -> int | None:
        trainer = self.trainer
        return None if trainer is None else int(trainer.current_epoch)

    def _loader(self, split: str, train: bool) -> ShardLoader:
        cfg = self.cfg
        return make_loader(
            self.shard_set, split, batch_size=int(cfg.micro_batch_size or cfg.batch_size), window=cfg.window,
            max_frames=cfg.max_frames if cfg.window is None else None,
            seed=split_seed(cfg.seed, split), shuffle=train, shuffle_buffer=cfg.shuffle_buffer,
            drop_last=cfg.drop_last and train, num_workers=cfg.num_workers, rank=self.rank, world_size=self.world_size,
            epoch_fn=self._current_epoch if train else (lambda: 0), pin_memory=cfg.pin_memory,
        )

    def train_dataloader(self) -> ShardLoader:
        return self._loader(self.cfg.train_split, train=True)

    def val_dataloader(self) -> ShardLoader:
        return self._loader(self.cfg.val_split, train=False)

    def test_dataloader(self) -> ShardLoader:
        return self._loader(self.cfg.test_split, train=False)
