"""Make gathered list states independent of how samples were spread over ranks.

Under DDP each rank holds a different share of the samples; torchmetrics concatenates the list
states rank after rank. Metrics whose value depends on sample order (a seeded shuffle, random
pairs) take an optional global sample `index` with each update and sort by it after gathering,
so 1 rank and N ranks see the same order. Without indices the gathered order is used as is.
An update may hold no samples (a rank that got no rows in a step): it adds nothing.
"""

from __future__ import annotations

import torch

_NO_INDEX = -1


class MetricInputError(ValueError):
    """Inputs of a metric have the wrong shape, are too few, or mix indexed and unindexed updates."""


def index_rows(index: torch.Tensor | None, rows: int, device: torch.device) -> torch.Tensor:
    """The index state of one update: the given global indices, or a marker meaning 'none given'."""
    if index is None:
        return torch.full((rows,), _NO_INDEX, dtype=torch.long, device=device)
    index = torch.as_tensor(index, dtype=torch.long, device=device).reshape(-1)
    if index.numel() != rows:
        raise MetricInputError(f"index has {index.numel()} entries for {rows} samples")
    if rows and int(index.min()) < 0:
        raise MetricInputError("sample indices must be >= 0")
    return index


def sort_by_index(index: torch.Tensor, *values: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """`values` reordered by their global sample index (unchanged when no index was given)."""
    given = index != _NO_INDEX
    if not bool(given.any()):
        return values
    if not bool(given.all()):
        raise MetricInputError("some updates gave a sample index and some did not: give it always or never")
    order = torch.argsort(index, stable=True)
    if bool((index[order][1:] == index[order][:-1]).any()):
        raise MetricInputError("the same sample index was given twice")
    return tuple(v[order] for v in values)
