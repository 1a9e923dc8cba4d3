"""The run's structured config: one dataclass per room, merged in one order.

Merge order (lowest to highest): these dataclass defaults -> mgpt/conf/config.yaml and the chosen group
files (they only change values) -> experiment file -> command-line overrides.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from mgpt.data.config import DataConfig
from mgpt.evaluator.config import EvaluatorConfig
from mgpt.lm.config import LMConfig
from mgpt.lm.stage_config import InstructConfig, PretrainConfig, RecipeConfig
from mgpt.vq.config import VQConfig


@dataclass
class ModelConfig:
    vq: VQConfig = field(default_factory=VQConfig)
    lm: LMConfig = field(default_factory=LMConfig)
    evaluator: EvaluatorConfig = field(default_factory=EvaluatorConfig)


@dataclass
class OptimConfig:
    lr: float = 1e-4
    weight_decay: float = 0.0
    betas: tuple[float, float] = (0.9, 0.99)
    warmup_steps: int = 1000
    # Cosine decay to lr * min_lr_ratio at trainer.max_steps.
    min_lr_ratio: float = 0.1


# Enumerated settings are enums, so a typo fails when the config is composed, naming the valid
# values. Lower-case member names: OmegaConf reads an enum field from YAML by member name.
class Accelerator(StrEnum):
    auto = "auto"
    cpu = "cpu"
    gpu = "gpu"


class Strategy(StrEnum):
    # All three write sharded DCP checkpoints, so runs can move between them.
    single = "single"
    ddp = "ddp"
    fsdp = "fsdp"
    ddp_spawn = "ddp_spawn"  # DDP in spawned processes (inside notebooks and pytest)


class LoggerKind(StrEnum):
    csv = "csv"
    tensorboard = "tensorboard"
    wandb = "wandb"


@dataclass
class TrainerConfig:
    accelerator: Accelerator = Accelerator.auto
    # "auto": every GPU of the node (SLURM_NTASKS_PER_NODE / LOCAL_WORLD_SIZE when launched).
    devices: Any = "auto"
    # 0 = from the environment (SLURM_NNODES, or torchrun's WORLD_SIZE / LOCAL_WORLD_SIZE).
    num_nodes: int = 0
    strategy: Strategy = Strategy.single
    # Module class names sharded one by one under fsdp (e.g. T5Block, ResidualStack).
    fsdp_wrap: list[str] = field(default_factory=list)
    # "auto": bf16-mixed where the GPU supports it; else 32-true for the LM (T5 overflows in
    # fp16) and 16-mixed for the tokenizer on GPUs; 32-true on CPU. Or any Lightning precision.
    precision: str = "auto"
    max_steps: int = 1000
    val_every_steps: int = 500
    log_every_steps: int = 50
    limit_val_batches: Any = 1.0
    # Largest batch one device holds; the global batch (data.batch_size) is split over devices and,
    # past this, over gradient-accumulation steps (mgpt.train.batching).
    max_micro_batch: int | None = None
    gradient_clip_val: float | None = None
    deterministic: bool = False
    enable_progress_bar: bool = True
    checkpoint_every_steps: int = 1000
    keep_last_checkpoints: int = 3
    # resume= and init_from= check every checkpoint file's size against its COMPLETE marker, and
    # its SHA-256 (one extra read of the checkpoint) unless this is false.
    verify_checkpoint_sha256: bool = True


@dataclass
class LoggerConfig:
    # wandb falls back to offline without key or network; tensorboard needs `mgpt[tensorboard]`.
    kind: LoggerKind = LoggerKind.csv
    # More loggers next to `kind`, e.g. `logger=wandb logger.also=[csv]`.
    also: list[LoggerKind] = field(default_factory=list)
    # W&B: None = WANDB_PROJECT (else "mgpt") and WANDB_ENTITY (else the account's default).
    project: str | None = None
    entity: str | None = None
    # None = ungrouped, or inside a Hydra sweep (-m) the sweep's folder: its runs form one group.
    group: str | None = None


@dataclass
class RunConfig:
    stage: str = "vqvae"
    seed: int = 0
    # none | auto | path of a checkpoint folder
    resume: str = "none"
    # Checkpoint (or exported bundle) to start from: the tokenizer for LM stages, the pre-trained
    # LM for instruct.
    init_from: str | None = None
    tokenizer_ckpt: str | None = None
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    # LM stages: the pre-training mixture and the instruction-tuning data (mgpt/lm/stage_config.py).
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    instruct: InstructConfig = field(default_factory=InstructConfig)
    # The paper's per-size schedule and batch of the LM stages (`recipe=paper-base` ...).
    recipe: RecipeConfig = field(default_factory=RecipeConfig)
    # Lightning callbacks of your own, `{_target_: package.Class, arg: value}` each, run after the
    # built-in ones (checkpointing, data position, seeding, preemption, throughput, lr monitor).
    callbacks: list[Any] = field(default_factory=list)
