"""Settings of the two LM training stages (pre-training mixture, instruction tuning).

They sit in RunConfig as `pretrain` and `instruct` (mgpt/train/config.py); the model itself is
configured by `model.lm` (mgpt/lm/config.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

# Objectives of the pre-training mixture: T5 span corruption over the motion string, the caption
# or the caption followed by the motion, and supervised translation text->motion / motion->text.
PRETRAIN_OBJECTIVES = ("span_motion", "span_text", "span_mixed", "t2m", "m2t")


class TaskSampling(StrEnum):
    """How the instruction stage picks the task of an example (a typo fails at composition)."""

    balanced = "balanced"  # every allowed task equally likely (times instruct.task_weights, when given)
    natural = "natural"  # the data's task mix (pair shards: their pair counts; token shards: a task the motion serves)


TASK_SAMPLING = tuple(TaskSampling)


def _default_mixture() -> dict[str, float]:
    return {name: 1.0 for name in PRETRAIN_OBJECTIVES}


@dataclass
class PretrainConfig:
    # Relative weight of each objective (0 switches it off). An example whose motion cannot serve
    # the drawn objective (text objectives need a caption) is drawn again among those it can serve.
    mixture: dict[str, float] = field(default_factory=_default_mixture)
    # A saved MotionVocab folder to use instead of training one on the train captions (pin the
    # vocabulary across runs, or reuse the one of an earlier run).
    vocab: str | None = None


@dataclass
class InstructConfig:
    # Folder of instruction-pair shards (data_pipelines/build_instruction_pairs.py); None = fill
    # templates on the fly from the token shards in data.shards.
    pairs: str | None = None
    sampling: TaskSampling = TaskSampling.balanced
    # Relative task weights under balanced sampling; tasks not named keep weight 1, 0 drops a task.
    # Empty by default, so Hydra adds keys with a leading +: `+instruct.task_weights.t2m=3` or
    # `'+instruct.task_weights={t2m:3,m2t:2}'`.
    task_weights: dict[str, float] = field(default_factory=dict)
    # Validation examples per task and val motion (token mode): templates drawn with a fixed seed.
    val_draws_per_motion: int = 1


@dataclass
class StageSchedule:
    max_steps: int
    lr: float


def _pretrain_schedule() -> StageSchedule:
    return StageSchedule(max_steps=300_000, lr=2e-4)


def _instruct_schedule() -> StageSchedule:
    return StageSchedule(max_steps=300_000, lr=1e-4)


@dataclass
class RecipeConfig:
    """The paper's per-size training settings (its Table 14) for the two LM stages, which read
    them from here (mgpt/conf/stage/pretrain.yaml, instruct.yaml). `recipe=paper-small|paper-base|
    paper-large` (mgpt/conf/recipe/) also chooses the model presets; these defaults are paper-base.

    `batch_size` is per device (the LM stage files set data.batch_per_device): the paper
    does not say, its code counts the batch per process, and the paper trains small and base on 8
    GPUs, large on 64. The global batch is batch_size x GPUs (printed at the start of a run)."""

    name: str = "paper-base"
    batch_size: int = 16
    pretrain: StageSchedule = field(default_factory=_pretrain_schedule)
    instruct: StageSchedule = field(default_factory=_instruct_schedule)
