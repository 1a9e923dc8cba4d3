"""The global-batch rule: `data.batch_size` is the global batch, whatever the number of GPUs.

    world = devices_per_node * num_nodes
    micro = global_batch / world                      (per device, per forward)
    if micro > max_micro_batch:  accumulate = ceil(micro / max_micro_batch), micro /= accumulate
    global_batch == micro * world * accumulate        (must hold exactly, else a clear error)

So going from 8 to 64 GPUs keeps the optimisation identical (same global batch, same lr schedule);
only the per-device share and accumulation change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


class BatchSizeError(ValueError):
    pass


@dataclass(frozen=True)
class Batching:
    global_batch: int
    world_size: int
    micro_batch: int
    accumulate: int


def resolve_batching(global_batch: int, world_size: int, max_micro_batch: int | None = None) -> Batching:
    if global_batch <= 0 or world_size <= 0:
        raise BatchSizeError(f"batch size {global_batch} and world size {world_size} must be positive")
    if global_batch % world_size:
        raise BatchSizeError(
            f"global batch {global_batch} does not split evenly over {world_size} devices; "
            f"choose data.batch_size as a multiple of {world_size}"
        )
    micro = global_batch // world_size
    accumulate = 1
    if max_micro_batch is not None and micro > max_micro_batch:
        accumulate = math.ceil(micro / max_micro_batch)
        while micro % accumulate:
            accumulate += 1
        micro //= accumulate
    return Batching(global_batch, world_size, micro, accumulate)
