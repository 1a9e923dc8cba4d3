"""The torch device a command-line `--device` names (refused in one line when it cannot be used),
and the rank and world size of this process."""

from __future__ import annotations

from typing import Any

import torch
import torch.distributed as dist


class DeviceError(ValueError):
    """A --device value that is not a torch device, or names hardware this machine lacks."""


def resolve_device(name: str | torch.device) -> torch.device:
    """ "auto" -> the first CUDA GPU when there is one, else the CPU; "cpu", "cuda", "cuda:N", "mps"."""
    if str(name) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        raise DeviceError(f"--device {name!r} is not a device: use auto, cpu, cuda or cuda:N") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise DeviceError(f"--device {name}: no CUDA GPU is available here (use cpu or auto)")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise DeviceError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA GPU(s)")
    elif device.type == "mps" and not torch.backends.mps.is_available():
        raise DeviceError(f"--device {name}: MPS is not available here (use cpu or auto)")
    elif device.type not in ("cpu", "cuda", "mps"):
        raise DeviceError(f"--device {name}: only cpu, cuda and mps devices are supported")
    return device


def rank_world(trainer: Any = None) -> tuple[int, int]:
    """(rank, world size) of this process: the Lightning Trainer's when one is given, else the
    initialised process group's, else (0, 1)."""
    if trainer is not None:
        return int(trainer.global_rank), int(trainer.world_size)
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1
