"""Logs samples/s (and tokens/s when the batch says how many tokens it holds) and GPU memory."""

from __future__ import annotations

import time

import lightning as L
import torch

from mgpt.train.callbacks import samples_in_batch


class Throughput(L.Callback):
    def __init__(self, every_n_steps: int = 50) -> None:
        self.every_n_steps = every_n_steps
        self._t0: float | None = None
        self._samples = 0
        self._tokens = 0

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if self._t0 is None:
            self._t0 = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self._samples += samples_in_batch(batch) * trainer.world_size
        if isinstance(batch, dict) and "num_tokens" in batch:
            self._tokens += int(batch["num_tokens"]) * trainer.world_size
        if trainer.global_step % self.every_n_steps or self._t0 is None:
            return
        elapsed = max(time.perf_counter() - self._t0, 1e-9)
        stats = {"throughput/samples_per_s": self._samples / elapsed}
        if self._tokens:
            stats["throughput/tokens_per_s"] = self._tokens / elapsed
        if torch.cuda.is_available() and pl_module.device.type == "cuda":
            stats["memory/max_allocated_gib"] = torch.cuda.max_memory_allocated(pl_module.device) / 2**30
        pl_module.log_dict(stats, on_step=True, rank_zero_only=True)
        self._t0, self._samples, self._tokens = time.perf_counter(), 0, 0
