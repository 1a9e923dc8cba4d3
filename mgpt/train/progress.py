"""Training progress counted in optimizer steps of `trainer.max_steps` (runs are step-based, so
Lightning's epoch bar reads `Epoch 0/-2`): a tqdm bar on a terminal, periodic plain lines
(mgpt.progress.PlainProgress) when stdout is not one (log files, SLURM output)."""

from __future__ import annotations

import sys
from typing import Any

import lightning as L
from lightning.pytorch.callbacks import ProgressBar, TQDMProgressBar
from lightning.pytorch.callbacks.progress.tqdm_progress import _update_n

from mgpt.progress import PlainProgress, is_terminal


def _short(metrics: dict[str, Any]) -> dict[str, str]:
    out = {}
    for key, value in metrics.items():
        if key == "v_num":
            continue
        out[key] = f"{value:.4g}" if isinstance(value, float) else str(value)
    return out


class StepProgressBar(TQDMProgressBar):
    """Lightning's tqdm bar, with the training bar at `global_step / max_steps`."""

    def on_train_epoch_start(self, trainer: L.Trainer, *_: Any) -> None:
        super().on_train_epoch_start(trainer)
        bar = self.train_progress_bar
        bar.reset(total=trainer.max_steps)
        bar.n = trainer.global_step
        bar.set_description("train steps")

    def on_train_batch_end(
        self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        step = trainer.global_step
        if self._should_update(step, trainer.max_steps):
            _update_n(self.train_progress_bar, step)
            self.train_progress_bar.set_postfix(self.get_metrics(trainer, pl_module))


class PlainProgressBar(ProgressBar):
    """One line every MGPT_PROGRESS_EVERY_S seconds while training and validating, and one at the end of each."""

    def __init__(self) -> None:
        super().__init__()
        self._enabled = True
        self._train: PlainProgress | None = None
        self._val: PlainProgress | None = None

    def disable(self) -> None:
        self._enabled = False

    def enable(self) -> None:
        self._enabled = True

    @property
    def is_enabled(self) -> bool:
        return self._enabled

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._enabled:
            self._train = PlainProgress(
                total=trainer.max_steps, desc="train", unit="steps", initial=trainer.global_step, stream=sys.stdout
            )

    def on_train_batch_end(
        self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        if self._train is not None:
            self._train.set_postfix(_short(self.get_metrics(trainer, pl_module)))
            self._train.update_to(trainer.global_step)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._train is not None:
            self._train.set_postfix(_short(self.get_metrics(trainer, pl_module)))
            self._train.close()

    def on_validation_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._enabled and not trainer.sanity_checking:
            total = int(sum(b for b in trainer.num_val_batches if b != float("inf")))
            self._val = PlainProgress(
                total=total or None, desc=f"validation at step {trainer.global_step}", unit="batches", stream=sys.stdout
            )

    def on_validation_batch_end(
        self,
        trainer: L.Trainer,
        pl_module: L.LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        if self._val is not None:
            self._val.update()

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._val is not None:
            self._val.close()
            self._val = None


def progress_bar() -> ProgressBar:
    return StepProgressBar() if is_terminal(sys.stdout) else PlainProgressBar()
