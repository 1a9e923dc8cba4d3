"""Where the run is: devices and nodes from SLURM or torchrun, precision per stage, the strategy.

This is the one place that chooses parallelism and precision; models and tasks never do.
"""

from __future__ import annotations

import os
from typing import Any

import torch

from mgpt.train.strategies import DCPDDPStrategy, DCPFSDPStrategy, DCPSingleDeviceStrategy

LM_STAGES = {"pretrain", "instruct"}


def accelerator_name(requested: str) -> str:
    if requested != "auto":
        return requested
    return "gpu" if torch.cuda.is_available() else "cpu"


def num_nodes_from_env(configured: int) -> int:
    if configured > 0:
        return configured
    if os.environ.get("SLURM_NNODES"):
        return int(os.environ["SLURM_NNODES"])
    if os.environ.get("WORLD_SIZE") and os.environ.get("LOCAL_WORLD_SIZE"):
        return max(1, int(os.environ["WORLD_SIZE"]) // int(os.environ["LOCAL_WORLD_SIZE"]))
    return 1


def devices_from_env(configured: Any, accelerator: str) -> int:
    if configured not in ("auto", None, -1):
        return int(configured)
    for var in ("SLURM_NTASKS_PER_NODE", "LOCAL_WORLD_SIZE", "SUBMITIT_LOCAL_NTASKS"):
        value = os.environ.get(var, "")
        if value.isdigit():
            return int(value)
    if accelerator == "gpu":
        return max(1, torch.cuda.device_count())
    return 1


def precision_for(stage: str, requested: str, accelerator: str) -> str:
    """bf16-mixed where supported; else 32-true for the LM (T5 overflows in fp16), 16-mixed for the rest."""
    if requested != "auto":
        if stage in LM_STAGES and requested.startswith("16"):
            raise ValueError(
                f"precision {requested} is unsafe for stage {stage}: T5 overflows in fp16; use bf16-mixed or 32-true"
            )
        return requested
    if accelerator != "gpu":
        return "32-true"
    if torch.cuda.is_bf16_supported():
        return "bf16-mixed"
    return "32-true" if stage in LM_STAGES else "16-mixed"


def build_strategy(name: str, accelerator: str, fsdp_wrap: list[str]):
    backend = "nccl" if accelerator == "gpu" else "gloo"
    if name == "single":
        device = "cuda:0" if accelerator == "gpu" else "cpu"
        return DCPSingleDeviceStrategy(device=device)
    if name == "ddp":
        return DCPDDPStrategy(process_group_backend=backend)
    if name == "ddp_spawn":  # tests inside pytest: processes spawned rather than re-executed
        return DCPDDPStrategy(process_group_backend=backend, start_method="spawn")
    if name == "fsdp":
        return DCPFSDPStrategy(wrap=list(fsdp_wrap), process_group_backend=backend)
    raise ValueError(f"unknown strategy {name!r}; use single, ddp or fsdp")
