"""AdamW with linear warmup then cosine decay, stepped every optimizer step (shared by the stages).

lr(step) = lr * (step + 1) / warmup_steps during warmup (the first step already moves), then
cosine from lr down to lr * min_lr_ratio at max_steps, and flat after it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import torch


class OptimConfigError(ValueError):
    """Optimizer settings that cannot be used."""


def lr_factor(step: int, warmup_steps: int, max_steps: int, min_lr_ratio: float) -> float:
    """Multiplier of the base lr at optimizer step `step` (0-based)."""
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    decay_steps = max(1, max_steps - warmup_steps)
    progress = min(1.0, (step - warmup_steps) / decay_steps)
    return min_lr_ratio + (1.0 - min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def decay_groups(module: torch.nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """Parameter groups: weight decay on matrices, none on vectors (norm scales, biases)."""
    decay, no_decay = [], []
    for param in module.parameters():
        if param.requires_grad:
            (decay if param.ndim >= 2 else no_decay).append(param)
    groups = [{"params": decay, "weight_decay": weight_decay}]
    if no_decay:
        groups.append({"params": no_decay, "weight_decay": 0.0})
    return groups


def build_optimizer_and_schedule(params: Iterable[Any], optim_cfg: Any, max_steps: int) -> dict[str, Any]:
    """Lightning's `configure_optimizers` answer: AdamW over `params` (tensors or parameter
    groups) and the per-step warmup + cosine schedule from `optim_cfg` (lr, weight_decay, betas,
    warmup_steps, min_lr_ratio)."""
    lr, warmup, ratio = float(optim_cfg.lr), int(optim_cfg.warmup_steps), float(optim_cfg.min_lr_ratio)
    if lr <= 0 or warmup < 0 or not 0.0 <= ratio <= 1.0 or max_steps <= 0:
        raise OptimConfigError(
            f"optim: need lr > 0, warmup_steps >= 0, 0 <= min_lr_ratio <= 1 and max_steps > 0; got lr={lr}, "
            f"warmup_steps={warmup}, min_lr_ratio={ratio}, max_steps={max_steps}"
        )
    betas = tuple(float(b) for b in optim_cfg.betas)
    optimizer = torch.optim.AdamW(params, lr=lr, betas=betas, weight_decay=float(optim_cfg.weight_decay))
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: lr_factor(step, warmup, max_steps, ratio))
    return {"optimizer": optimizer, "lr_scheduler": {"scheduler": schedule, "interval": "step", "frequency": 1}}
