"""Which module builds each training stage.

A stage module exposes `build(cfg) -> (LightningModule, LightningDataModule)`; it knows nothing of
ranks, strategies or checkpoint formats (those are applied from outside, in `mgpt.train`).
"""

from __future__ import annotations

import importlib
from typing import Any

STAGES = {
    "vqvae": "mgpt.stages.vqvae",
    "pretrain": "mgpt.stages.pretrain",
    "instruct": "mgpt.stages.instruct",
    "evaluator": "mgpt.stages.evaluator",
}


class UnknownStageError(ValueError):
    pass


def build_stage(cfg: Any):
    """Import the stage's module and let it build its LightningModule and DataModule."""
    name = cfg.stage
    if name not in STAGES:
        raise UnknownStageError(f"unknown stage {name!r}; choose one of {', '.join(sorted(STAGES))}")
    module = importlib.import_module(STAGES[name])
    return module.build(cfg)
