"""The batch rule: `data.batch_size` is the global batch (the default) or, with
data.batch_per_device (the LM stages' paper recipes), one device's share of it.

    world = devices_per_node * num_nodes
    global_batch = batch_size                 (default)     or  batch_size * world   (per device)
    micro = global_batch / world                            (per device, per forward)
    if micro > max_micro_batch:  accumulate = ceil(micro / max_micro_batch), micro /= accumulate
    global_batch == micro * world * accumulate              (must hold exactly, else a clear error)

With a global batch, going from 8 to 64 GPUs keeps the optimisation identical (same global batch,
same lr schedule); only the per-device share and accumulation change. With a per-device batch the
global batch is 8 times larger on 64 GPUs than on 8, as in the paper's code.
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

    def describe(self, batch_size: int, per_device: bool) -> str:
        """One line for the start of a run."""
        scope = "per device" if per_device else "global"
        return (
            f"batch: data.batch_size={batch_size} ({scope}) -> global batch {self.global_batch} = "
            f"{self.micro_batch} per device x {self.world_size} device(s) x {self.accumulate} accumulation step(s)"
        )


def resolve_batching(
    batch_size: int, world_size: int, max_micro_batch: int | None = None, per_device: bool = False
) -> Batching:
    if batch_size <= 0 or world_size <= 0:
        raise BatchSizeError(f"batch size {batch_size} and world size {world_size} must be positive")
    global_batch = batch_size * world_size if per_device else batch_size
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
