"""The contrastive objective of the T2M evaluator (a margin loss on Euclidean distances).

Matched text/motion pairs are pulled together (squared distance); mismatched pairs are pushed
until they are at least `margin` apart (squared hinge). Negatives are made, as in the original
training, by pairing every caption with the motion a fixed offset further down the batch. The
offset is drawn from 1..B-1: an offset of 0 (which the original could draw) would label
matched pairs as negatives.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def margin_contrastive_loss(a: torch.Tensor, b: torch.Tensor, negative: torch.Tensor, margin: float) -> torch.Tensor:
    """Mean over rows of d^2 for positives and max(margin - d, 0)^2 for negatives.

    a, b: (B, E) embeddings; negative: (B,) bool or 0/1, True where the row is a mismatched pair.
    """
    dist = F.pairwise_distance(a, b)
    negative = negative.to(dist.dtype)
    pulled = (1.0 - negative) * dist.pow(2)
    pushed = negative * torch.clamp(margin - dist, min=0.0).pow(2)
    return (pulled + pushed).mean()


def shifted_negatives(batch_size: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Indices that pair row i with row (i + s) mod B, for one random s in 1..B-1."""
    if batch_size < 2:
        raise ValueError("contrastive training needs batches of at least 2 pairs")
    shift = int(torch.randint(1, batch_size, (1,), generator=generator))
    return (torch.arange(batch_size) + shift) % batch_size


def evaluator_contrastive_loss(
    text_emb: torch.Tensor,
    motion_emb: torch.Tensor,
    margin: float,
    generator: torch.Generator | None = None,
) -> dict[str, torch.Tensor]:
    """Positive + shifted-negative loss of a batch of matched (text_emb[i], motion_emb[i]).

    Returns {"loss", "loss_pos", "loss_neg"}.
    """
    batch = text_emb.shape[0]
    positives = margin_contrastive_loss(text_emb, motion_emb, torch.zeros(batch, dtype=torch.bool), margin)
    shuffled = motion_emb[shifted_negatives(batch, generator)]
    negatives = margin_contrastive_loss(text_emb, shuffled, torch.ones(batch, dtype=torch.bool), margin)
    return {"loss": positives + negatives, "loss_pos": positives, "loss_neg": negatives}
