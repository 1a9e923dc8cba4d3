"""The two collectives the codebook needs; both do nothing outside an initialised process group.

Every rank runs the same codebook arithmetic on the same inputs (summed statistics, rank 0's
reset candidates), so the codebooks stay bitwise identical without broadcasting the buffers.
"""

from __future__ import annotations

import torch
import torch.distributed as dist


def distributed_active() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def all_reduce_sum_(tensor: torch.Tensor) -> torch.Tensor:
    """Sum `tensor` over all ranks, in place; returns it."""
    if distributed_active():
        dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor


def broadcast_from_rank0_(tensor: torch.Tensor) -> torch.Tensor:
    """Overwrite `tensor` on every rank with rank 0's values, in place; returns it."""
    if distributed_active():
        dist.broadcast(tensor, src=0)
    return tensor
