"""One training run: seed, record the run folder, build the stage, fit (or resume), write metrics."""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import lightning as L
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from lightning.fabric.plugins.environments import SLURMEnvironment
from lightning.pytorch.callbacks import LearningRateMonitor
from lightning.pytorch.utilities import rank_zero_info
from omegaconf import DictConfig, OmegaConf, open_dict

from mgpt.checkpoint.folders import CheckpointError, is_complete, latest_checkpoint
from mgpt.train.batching import Batching, resolve_batching
from mgpt.train.callbacks import DataPosition, PeriodicCheckpoint, StepSeeding
from mgpt.train.environment import accelerator_name, build_strategy, devices_from_env, num_nodes_from_env, precision_for
from mgpt.train.hparams import run_hyperparameters
from mgpt.train.loggers import build_loggers, finish_loggers, log_hyperparameters
from mgpt.train.preemption import Preemption
from mgpt.train.progress import progress_bar
from mgpt.train.registry import build_stage
from mgpt.train.run_info import git_revision, sweep_name, update_run_info, write_run_info
from mgpt.train.startup import startup_summary
from mgpt.train.submitit_env import SubmititLocalEnvironment
from mgpt.train.throughput import Throughput


def current_run_dir() -> Path:
    try:
        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:  # called outside a Hydra app (tests, notebooks)
        return Path.cwd()


def resolve_resume(resume: str, checkpoint_dir: Path) -> Path | None:
    """none -> start fresh; auto -> newest complete checkpoint of this run folder (or fresh); else a path."""
    if resume in ("none", "", None):
        return None
    if resume == "auto":
        return latest_checkpoint(checkpoint_dir)
    path = Path(resume)
    if not is_complete(path):
        raise CheckpointError(f"resume={resume}: not a complete checkpoint folder (it must hold a COMPLETE marker)")
    return path


def user_callbacks(entries: list) -> list[L.Callback]:
    """The config's `callbacks:` list, each `{_target_: ..., **kwargs}` built with Hydra's instantiate."""
    built = []
    for i, entry in enumerate(entries):
        try:
            callback = instantiate(entry)
        except Exception as err:  # a wrong _target_ or argument is a config mistake: one line
            raise ValueError(f"callbacks[{i}]: {' '.join(str(err).split())}") from err
        if not isinstance(callback, L.Callback):
            raise ValueError(f"callbacks[{i}]: {type(callback).__name__} is not a lightning Callback")
        built.append(callback)
    return built


def build_trainer(
    cfg: DictConfig, run_dir: Path, resume_from: Path | None = None
) -> tuple[L.Trainer, PeriodicCheckpoint, Batching]:
    t = cfg.trainer
    accelerator = accelerator_name(str(t.accelerator))
    devices = devices_from_env(t.devices, accelerator)
    num_nodes = num_nodes_from_env(t.num_nodes)
    batching = resolve_batching(
        cfg.data.batch_size, devices * num_nodes, t.max_micro_batch, per_device=bool(cfg.data.batch_per_device)
    )
    with open_dict(cfg):
        cfg.data.micro_batch_size = batching.micro_batch
    checkpoint = PeriodicCheckpoint(run_dir / "checkpoints", t.checkpoint_every_steps, t.keep_last_checkpoints)
    checkpoint_config = OmegaConf.to_yaml(cfg, resolve=True)
    # DDP over one device is plain single-device training (same checkpoint format).
    strategy_name = "single" if batching.world_size == 1 and t.strategy == "ddp" else str(t.strategy)
    strategy = build_strategy(strategy_name, accelerator, list(t.fsdp_wrap))
    strategy.extra_checkpoint_files = {"config.yaml": checkpoint_config}
    strategy.verify_checkpoint_sha256 = bool(t.verify_checkpoint_sha256)

    callbacks = [
        DataPosition(),
        StepSeeding(cfg.seed),
        checkpoint,
        Preemption(checkpoint),
        Throughput(),
        LearningRateMonitor(logging_interval="step"),
        *user_callbacks(cfg.callbacks),
    ]
    if t.enable_progress_bar:
        callbacks.append(progress_bar())
    plugins = []
    if SubmititLocalEnvironment.detect():
        plugins.append(SubmititLocalEnvironment())
    elif os.environ.get("SLURM_JOB_ID"):
        # Preemption (our callback) saves and requeues; Lightning's own SLURM requeue stays off.
        plugins.append(SLURMEnvironment(auto_requeue=False))
    lg = cfg.logger
    loggers = build_loggers(
        [lg.kind, *lg.also],
        run_dir,
        lg.project,
        lg.group or sweep_name(),
        run_dir.name,
        entity=lg.entity,
        resumed_from=resume_from,
    )
    log_hyperparameters(loggers, run_hyperparameters(cfg, batching, git_revision()))
    trainer = L.Trainer(
        accelerator=accelerator,
        devices=devices,
        num_nodes=num_nodes,
        strategy=strategy,
        precision=precision_for(cfg.stage, t.precision, accelerator),
        max_steps=t.max_steps,
        max_epochs=-1,
        val_check_interval=t.val_every_steps,
        check_val_every_n_epoch=None,
        log_every_n_steps=t.log_every_steps,
        limit_val_batches=t.limit_val_batches,
        accumulate_grad_batches=batching.accumulate,
        gradient_clip_val=t.gradient_clip_val,
        deterministic=t.deterministic,
        enable_progress_bar=t.enable_progress_bar,
        enable_checkpointing=False,  # PeriodicCheckpoint writes the sharded checkpoints
        use_distributed_sampler=False,  # the data module's ResumableDistributedSampler splits data
        default_root_dir=str(run_dir),
        callbacks=callbacks,
        logger=loggers,
        plugins=plugins,
    )
    return trainer, checkpoint, batching


@dataclass
class PreparedRun:
    """A run with its trainer, stage and data built, ready to fit."""

    cfg: DictConfig
    run_dir: Path
    trainer: L.Trainer
    module: L.LightningModule
    datamodule: L.LightningDataModule
    resume_from: Path | None


def prepare_run(cfg: DictConfig, run_dir: Path | None = None) -> PreparedRun:
    """Everything before training; the errors raised here are the config's and the data's."""
    run_dir = run_dir or current_run_dir()
    L.seed_everything(cfg.seed, workers=True)
    resume_from = resolve_resume(cfg.resume, run_dir / "checkpoints")
    trainer, _, batching = build_trainer(cfg, run_dir, resume_from)
    if trainer.is_global_zero:
        write_run_info(
            run_dir, cfg, {"resumed_from": str(resume_from) if resume_from else None, "batching": asdict(batching)}
        )
    try:
        module, datamodule = build_stage(cfg)
    except Exception:
        rank_zero_info(startup_summary(cfg, trainer, None, batching, run_dir, resume_from))
        raise
    # What the stage started from (the LM stages: a pretrained folder, random weights or init_from).
    if trainer.is_global_zero and getattr(module, "start", None):
        update_run_info(run_dir, module.start)
    rank_zero_info(startup_summary(cfg, trainer, module, batching, run_dir, resume_from))
    return PreparedRun(cfg, run_dir, trainer, module, datamodule, resume_from)


def run(cfg: DictConfig, run_dir: Path | None = None) -> dict:
    return fit(prepare_run(cfg, run_dir))


def fit(prepared: PreparedRun) -> dict:
    cfg, run_dir, trainer, resume_from = prepared.cfg, prepared.run_dir, prepared.trainer, prepared.resume_from
    module, datamodule = prepared.module, prepared.datamodule
    started = time.perf_counter()
    trainer.fit(module, datamodule=datamodule, ckpt_path=str(resume_from) if resume_from else None)
    finish_loggers(trainer.loggers)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
    summary = {
        "stage": cfg.stage,
        "steps": int(trainer.global_step),
        "wall_time_s": round(time.perf_counter() - started, 2),
        "metrics": metrics,
        "resumed_from": str(resume_from) if resume_from else None,
    }
    if trainer.is_global_zero:
        (run_dir / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
