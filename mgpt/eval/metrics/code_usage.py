"""Codebook usage of a motion tokenizer: a histogram of the codes over a whole split (summed over
ranks), from which the perplexity exp(entropy) and the number of used codes follow."""

from __future__ import annotations

import torch
from torchmetrics import Metric


class CodeUsage(Metric):
    """Histogram of code indices; `compute` gives (perplexity, used codes)."""

    full_state_update = False

    def __init__(self, codebook_size: int, **kwargs: object) -> None:
        super().__init__(**kwargs)
        self.codebook_size = codebook_size
        self.add_state("counts", torch.zeros(codebook_size, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, indices: torch.Tensor) -> None:
        """indices: any shape; negative entries (padding) are ignored."""
        valid = indices[indices >= 0].reshape(-1)
        self.counts += torch.bincount(valid, minlength=self.codebook_size).to(self.counts)

    def compute(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(perplexity, used codes, the histogram itself), all over every rank's updates."""
        total = self.counts.sum().clamp_min(1.0)
        probs = self.counts / total
        entropy = -(probs * torch.log(probs.clamp_min(1e-12))).sum()
        return entropy.exp().float(), (self.counts > 0).sum().float(), self.counts.clone()
