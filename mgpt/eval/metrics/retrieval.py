"""Text-motion retrieval metrics in the evaluator's embedding space: R-Precision and MM Dist."""

from __future__ import annotations

import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from mgpt.eval.metrics.ordering import MetricInputError, index_rows, sort_by_index


def _check_pairs(text: torch.Tensor, motion: torch.Tensor) -> None:
    if text.ndim != 2 or text.shape != motion.shape:
        raise MetricInputError(
            f"expected matched (N, E) text and motion embeddings, got {tuple(text.shape)} and {tuple(motion.shape)}"
        )


class RPrecision(Metric):
    """Top-1..k retrieval accuracy inside shuffled groups of `group_size` matched pairs.

    The pairs are shuffled (seeded), cut into groups of `group_size` (an incomplete last group is
    dropped, as the protocol's loader does), and inside each group every query ranks the group's
    candidates by Euclidean distance. query="text" ranks the motions for each caption (as the
    T2M evaluation code does); query="motion" ranks the captions for each motion.

    Ties are ranked as a stable argsort of the distances orders them (the official evaluation
    code's ranking): a candidate exactly as close as the true partner is ranked before it when it
    comes earlier in the group. So a generator that returns one motion for every caption scores
    about k / group_size, not 1, and duplicated pairs are not all hits.
    compute() -> (top_k,) accuracies: [Top-1, Top-2, Top-3].
    """

    full_state_update = False
    higher_is_better = True

    def __init__(
        self, top_k: int = 3, group_size: int = 32, seed: int = 0, query: str = "text", **kwargs: object
    ) -> None:
        super().__init__(**kwargs)
        if query not in ("text", "motion"):
            raise ValueError(f"query must be 'text' or 'motion', got {query!r}")
        if not 1 <= top_k <= group_size:
            raise ValueError(f"need 1 <= top_k <= group_size, got top_k={top_k}, group_size={group_size}")
        self.top_k, self.group_size, self.seed, self.query = top_k, group_size, seed, query
        self.add_state("text", [], dist_reduce_fx="cat")
        self.add_state("motion", [], dist_reduce_fx="cat")
        self.add_state("index", [], dist_reduce_fx="cat")

    def update(self, text_emb: torch.Tensor, motion_emb: torch.Tensor, index: torch.Tensor | None = None) -> None:
        """text_emb[i] and motion_emb[i] are a matched pair; index: their global sample ids (optional)."""
        _check_pairs(text_emb, motion_emb)
        self.text.append(text_emb.detach().float())
        self.motion.append(motion_emb.detach().float())
        self.index.append(index_rows(index, text_emb.shape[0], text_emb.device))

    def compute(self) -> torch.Tensor:
        text, motion = sort_by_index(dim_zero_cat(self.index), dim_zero_cat(self.text), dim_zero_cat(self.motion))
        groups = text.shape[0] // self.group_size
        if groups == 0:
            raise MetricInputError(f"R-Precision needs at least {self.group_size} pairs, got {text.shape[0]}")
        order = torch.randperm(text.shape[0], generator=torch.Generator().manual_seed(self.seed)).to(text.device)
        chosen = order[: groups * self.group_size].view(groups, self.group_size)
        queries, candidates = (text, motion) if self.query == "text" else (motion, text)
        # Differences, not the |a|^2 + |b|^2 - 2ab expansion: identical candidates then get
        # bit-identical distances, so exact ties stay ties.
        dist = torch.cdist(
            queries[chosen].double(), candidates[chosen].double(), compute_mode="donot_use_mm_for_euclid_dist"
        )  # (G, S, S)
        matched = torch.diagonal(dist, dim1=1, dim2=2).unsqueeze(-1)
        # Rank of the true partner i = its position in a stable argsort of the query's row:
        # the candidates strictly closer, plus those equally close that come before i.
        before = torch.ones(self.group_size, self.group_size, dtype=torch.bool, device=dist.device).tril(-1)
        rank = ((dist < matched) | ((dist == matched) & before)).sum(-1).flatten()
        hits = rank.unsqueeze(-1) < torch.arange(1, self.top_k + 1, device=rank.device)
        return hits.double().mean(0).float()


class MultimodalDistance(Metric):
    """MM Dist: mean Euclidean distance between matched text and motion embeddings."""

    full_state_update = False
    higher_is_better = False

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)
        self.add_state("total", torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, text_emb: torch.Tensor, motion_emb: torch.Tensor) -> None:
        _check_pairs(text_emb, motion_emb)
        self.total += torch.linalg.vector_norm(text_emb.double() - motion_emb.double(), dim=-1).sum()
        self.count += text_emb.shape[0]

    def compute(self) -> torch.Tensor:
        if int(self.count) == 0:
            raise MetricInputError("MM Dist has no pairs")
        return (self.total / self.count).float()
