"""The thin LightningModule of both LM stages (the objective lives in mgpt/lm/objective.py).

Logs `train/loss` and `train/loss_<task>` for every task of the batch (pre-training objectives or
instruction tasks), and `val/loss` plus `val/loss_<task>` summed over the whole validation set
(reduced across ranks). Every checkpoint folder also receives the vocabulary's files, and the
trainer state a fingerprint of it that a resumed run must match.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import lightning as L
import torch

from mgpt.lm.objective import per_task_sums, seq2seq_loss
from mgpt.lm.stage_vocab import vocab_files, vocab_fingerprint
from mgpt.lm.vocab import MotionVocab, VocabError
from mgpt.stages.optim import build_optimizer_and_schedule, decay_groups
from mgpt.stages.step_logging import writes_step_logs

FINGERPRINT_KEY = "motion_vocab"


class LMTask(L.LightningModule):
    def __init__(
        self, model: torch.nn.Module, vocab: MotionVocab, task_names: Sequence[str], optim: Any, max_steps: int
    ) -> None:
        super().__init__()
        self.model = model
        self.vocab = vocab
        self.task_names = list(task_names)
        self.optim_cfg = optim
        self.max_steps = int(max_steps)
        self.fingerprint = vocab_fingerprint(vocab)
        # How the model started, for run.json (set by the stage that builds this module).
        self.start: dict[str, str] = {}
        self._val_sums: torch.Tensor | None = None
        self._val_counts: torch.Tensor | None = None

    def setup(self, stage: str) -> None:
        strategy = self.trainer.strategy
        extra = dict(getattr(strategy, "extra_checkpoint_files", {}) or {})
        strategy.extra_checkpoint_files = {**extra, **vocab_files(self.vocab)}

    def forward(self, **batch: torch.Tensor) -> Any:
        return self.model(**batch)

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        result = seq2seq_loss(self.model, batch)
        size = len(batch["task"])
        self.log("train/loss", result.token_mean, prog_bar=True, batch_size=size)
        if not writes_step_logs(self.trainer):
            return result.loss
        sums, counts = per_task_sums(result, batch["task"], self.task_names)
        for i in torch.nonzero(counts).flatten().tolist():
            rows = sum(t == self.task_names[i] for t in batch["task"])
            self.log(f"train/loss_{self.task_names[i]}", sums[i] / counts[i], batch_size=rows)
        return result.loss

    def on_validation_epoch_start(self) -> None:
        self._val_sums = torch.zeros(len(self.task_names), device=self.device)
        self._val_counts = torch.zeros(len(self.task_names), device=self.device)

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        sums, counts = per_task_sums(seq2seq_loss(self.model, batch), batch["task"], self.task_names)
        self._val_sums += sums
        self._val_counts += counts

    def on_validation_epoch_end(self) -> None:
        sums = self.trainer.strategy.reduce(self._val_sums, reduce_op="sum")
        counts = self.trainer.strategy.reduce(self._val_counts, reduce_op="sum")
        if counts.sum() <= 0:
            return
        # The values are already global (reduced above); sync_dist only averages equal numbers.
        self.log("val/loss", sums.sum() / counts.sum(), prog_bar=True, sync_dist=True)
        for i, name in enumerate(self.task_names):
            if counts[i] > 0:
                self.log(f"val/loss_{name}", sums[i] / counts[i], sync_dist=True)

    def configure_optimizers(self) -> dict[str, Any]:
        groups = decay_groups(self.model, float(self.optim_cfg.weight_decay))
        return build_optimizer_and_schedule(groups, self.optim_cfg, self.max_steps)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint[FINGERPRINT_KEY] = dict(self.fingerprint)

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        saved = checkpoint.get(FINGERPRINT_KEY)
        if saved is not None and saved != self.fingerprint:
            raise VocabError(
                f"the checkpoint was trained with another vocabulary ({saved}) than this run built "
                f"({self.fingerprint}); pin it with pretrain.vocab=<checkpoint folder>"
            )
