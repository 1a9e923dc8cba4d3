"""The LM training objective: token-level cross-entropy of the target, also summed per task.

Every batch carries the task (objective) name of each row, so the stages can report the loss of
each pre-training objective and each instruction task separately, from the same forward pass.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from mgpt.data.length_pool import LOSS_TOKENS
from mgpt.lm.examples import IGNORE_INDEX


@dataclass
class Seq2SeqLoss:
    # () what is optimised: the batch's summed token losses divided by its target tokens, or by its
    # LOSS_TOKENS when it has them (a length pool's batches: mgpt.data.length_pool)
    loss: torch.Tensor
    row_sum: torch.Tensor  # (B,) summed token losses of each row (detached)
    row_tokens: torch.Tensor  # (B,) target tokens of each row

    @property
    def token_mean(self) -> torch.Tensor:
        """() the mean loss per target token of the batch (what the stages log as train/loss)."""
        return self.row_sum.sum() / self.row_tokens.sum().clamp(min=1)


def seq2seq_loss(model: torch.nn.Module, batch: dict) -> Seq2SeqLoss:
    """Teacher-forced loss of a T5 model on a collated batch (input_ids, attention_mask, labels)."""
    labels = batch["labels"]
    # The decoder's inputs from the labels, not `labels=`: with labels the model computes a loss of
    # its own, which this function does not use.
    decoder_input_ids = model.prepare_decoder_input_ids_from_labels(labels=labels)
    logits = model(
        input_ids=batch["input_ids"], attention_mask=batch["attention_mask"], decoder_input_ids=decoder_input_ids
    ).logits
    token_loss = F.cross_entropy(
        logits.float().flatten(0, 1), labels.flatten(), ignore_index=IGNORE_INDEX, reduction="none"
    ).view(labels.shape)
    valid = labels != IGNORE_INDEX
    row_tokens = valid.sum(dim=1)
    row_sum = token_loss.sum(dim=1)
    tokens = batch.get(LOSS_TOKENS)
    loss = row_sum.sum() / (row_tokens.sum().clamp(min=1) if tokens is None else tokens)
    return Seq2SeqLoss(loss=loss, row_sum=row_sum.detach(), row_tokens=row_tokens)


def per_task_sums(result: Seq2SeqLoss, tasks: Sequence[str], names: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
    """(loss sums, token counts), one entry per name of `names` (a fixed order, so ranks agree)."""
    index = {name: i for i, name in enumerate(names)}
    unknown = sorted(set(tasks) - set(index))
    if unknown:
        raise ValueError(f"batch rows of task(s) {unknown} that this stage does not report ({', '.join(names)})")
    rows = torch.tensor([index[t] for t in tasks], device=result.row_sum.device)
    sums = torch.zeros(len(names), device=result.row_sum.device, dtype=torch.float32)
    counts = torch.zeros(len(names), device=result.row_sum.device, dtype=torch.float32)
    sums.index_add_(0, rows, result.row_sum.float())
    counts.index_add_(0, rows, result.row_tokens.float())
    return sums, counts
