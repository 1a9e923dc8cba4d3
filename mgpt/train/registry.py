"""Which module builds each training stage.

A stage module exposes `build(cfg) -> (LightningModule, LightningDataModule)`; it knows nothing of
ranks, strategies or checkpoint formats (those are applied from outside, in `mgpt.train`).
"""

from __future__ import annotations

from typing import Any

from mgpt.stages import evaluator, instruct, pretrain, vqvae

STAGES = {"vqvae": vqvae.build, "pretrain": pretrain.build, "instruct": instruct.build, "evaluator": evaluator.build}


class UnknownStageError(ValueError):
    pass


def build_stage(cfg: Any):
    """Let the stage's module build its LightningModule and DataModule."""
    name = cfg.stage
    if name not in STAGES:
        raise UnknownStageError(f"unknown stage {name!r}; choose one of {', '.join(sorted(STAGES))}")
    return STAGES[name](cfg)
