"""Preemption: on SIGUSR1 / SIGTERM save a checkpoint at the next step boundary, then (under SLURM)
requeue the job; the requeued job starts with `resume=auto` and continues from that checkpoint.

The signal handler only sets a flag; the save happens between steps, after every rank agrees (a
max all-reduce), so no rank is left waiting in a collective that others never join.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess

import lightning as L
import torch
import torch.distributed as dist

from mgpt.train.callbacks import PeriodicCheckpoint

log = logging.getLogger(__name__)

SIGNALS = (signal.SIGUSR1, signal.SIGTERM)


class Preemption(L.Callback):
    def __init__(self, checkpoint: PeriodicCheckpoint, requeue: bool | None = None) -> None:
        self.checkpoint = checkpoint
        self.requeue = requeue if requeue is not None else bool(os.environ.get("SLURM_JOB_ID"))
        self.received: int | None = None

    def _handler(self, signum, frame) -> None:
        self.received = signum

    def on_train_start(self, trainer, pl_module) -> None:
        # Installed here, after Lightning's own handlers, so these take precedence in training.
        for sig in SIGNALS:
            signal.signal(sig, self._handler)

    def _any_rank_signalled(self, device) -> bool:
        flag = torch.tensor([1.0 if self.received is not None else 0.0], device=device)
        if dist.is_available() and dist.is_initialized():
            dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        return bool(flag.item() > 0)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if not self._any_rank_signalled(pl_module.device):
            return
        path = self.checkpoint.save(trainer)
        log.warning("preempted (signal %s): saved %s", self.received, path)
        trainer.should_stop = True
        if self.requeue and trainer.is_global_zero:
            job = os.environ["SLURM_JOB_ID"]
            result = subprocess.run(["scontrol", "requeue", job], capture_output=True, text=True)
            if result.returncode != 0:
                log.error("scontrol requeue %s failed: %s", job, result.stderr.strip())
