"""Callbacks that make a run resumable exactly: periodic sharded saves, the data position, and
step-derived random state.

Exact resume = same weights, optimizer and scheduler (the checkpoint), the same next batches
(`DataPosition`: the sampler's global position), and the same random numbers (`StepSeeding`:
each step reseeds torch from (seed, step, rank), so the step *is* the RNG state and nothing
world-size dependent has to be stored).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.utilities import rank_zero_warn

from mgpt.checkpoint.dcp import prune
from mgpt.checkpoint.folders import step_dir_name


def _train_sampler(trainer: L.Trainer):
    loader = trainer.train_dataloader
    sampler = getattr(loader, "sampler", None)
    batch_sampler = getattr(loader, "batch_sampler", None)
    for s in (sampler, getattr(batch_sampler, "sampler", None)):
        if hasattr(s, "advance") and hasattr(s, "state_dict"):
            return s
    return None


class DataPosition(L.Callback):
    """Advances the train sampler's global position after every batch.

    The position itself is saved and restored by the DataModule (`StageDataModule` in
    mgpt.data.datamodule), because Lightning builds and starts iterating the train loader before any
    callback hook runs on resume. Comes before PeriodicCheckpoint in the callback list, so a save
    sees the batch counted.
    """

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        sampler = _train_sampler(trainer)
        if sampler is not None:
            sampler.advance(samples_in_batch(batch) * trainer.world_size)
        elif hasattr(trainer.train_dataloader, "advance"):  # a streaming ShardLoader counts batches
            trainer.train_dataloader.advance(1)

    def on_load_checkpoint(self, trainer, pl_module, checkpoint: dict[str, Any]) -> None:
        # Lightning files the DataModule's state under its class name and skips it silently when
        # that key is missing (a checkpoint from before the DataModule was renamed, or from a run
        # stopped before its first batch): say that the data starts again from the beginning.
        datamodule = getattr(trainer, "datamodule", None)
        if datamodule is not None and type(datamodule).__qualname__ not in checkpoint:
            rank_zero_warn(
                f"the checkpoint holds no data position for {type(datamodule).__qualname__}; "
                "the training data starts again from its first batch (weights, optimizer and step resume)"
            )


def samples_in_batch(batch: Any) -> int:
    if isinstance(batch, dict):
        for v in batch.values():
            if isinstance(v, torch.Tensor):
                return int(v.shape[0])
            if isinstance(v, list):
                return len(v)
    if isinstance(batch, (list, tuple)) and batch:
        return samples_in_batch(batch[0]) if not isinstance(batch[0], torch.Tensor) else int(batch[0].shape[0])
    if isinstance(batch, torch.Tensor):
        return int(batch.shape[0])
    raise TypeError(f"cannot tell the batch size of a {type(batch).__name__}")


class StepSeeding(L.Callback):
    """Reseed torch before every training batch from (seed, global step, rank)."""

    def __init__(self, seed: int) -> None:
        self.seed = seed

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        key = f"{self.seed}:{trainer.global_step}:{batch_idx % max(1, trainer.accumulate_grad_batches)}:{trainer.global_rank}"
        torch.manual_seed(int.from_bytes(hashlib.blake2b(key.encode(), digest_size=8).digest(), "little") >> 1)


class PeriodicCheckpoint(L.Callback):
    """Save a sharded checkpoint every `every_n_steps` optimizer steps and at the end; keep the last k."""

    def __init__(self, folder: Path, every_n_steps: int, keep_last: int = 3) -> None:
        self.folder = Path(folder)
        self.every_n_steps = every_n_steps
        self.keep_last = keep_last
        self._last_saved = -1

    def save(self, trainer: L.Trainer) -> Path:
        path = self.folder / step_dir_name(trainer.global_step)
        # The whole training state (optimizers, loops, callbacks), said explicitly: unset, Lightning
        # logs "`weights_only` was not set, defaulting to `False`" at every save, which reads like
        # an unsafe load. Loads never unpickle code (mgpt.checkpoint.dcp).
        trainer.save_checkpoint(str(path), weights_only=False)
        self._last_saved = trainer.global_step
        if trainer.is_global_zero:
            prune(self.folder, self.keep_last)
        return path

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        step = trainer.global_step
        if self.every_n_steps > 0 and step > 0 and step % self.every_n_steps == 0 and step != self._last_saved:
            self.save(trainer)

    def on_train_end(self, trainer, pl_module) -> None:
        if trainer.global_step != self._last_saved:
            self.save(trainer)
