"""The block a run prints once at start-up: what trains, on what data, on which devices, with
which batch arithmetic and precision, and where it writes."""

from __future__ import annotations

import json
from pathlib import Path

import lightning as L
from omegaconf import DictConfig

from mgpt.data.config import loader_workers, usable_cpus
from mgpt.data.datamodule import resolve_path
from mgpt.train.batching import Batching


def _count(n: int) -> str:
    for unit, size in (("B", 1e9), ("M", 1e6), ("K", 1e3)):
        if n >= size:
            return f"{n / size:.1f}{unit}"
    return str(n)


def _data_line(shards: str) -> str:
    path = resolve_path(shards)
    if not isinstance(path, Path):
        return f"{path} (streamed)"
    try:
        manifest = json.loads((path / "manifest.json").read_text())
    except (OSError, ValueError):
        return str(path)
    splits = ", ".join(
        f"{name} {info.get('samples', '?'):,}"
        for name, info in manifest.get("splits", {}).items()
        if isinstance(info, dict)
    )
    return f"{path} ({manifest.get('kind', 'shards')}; samples: {splits})"


def _workers_line(configured: int | None, processes_per_node: int) -> str:
    workers = loader_workers(configured, processes_per_node)
    how = "data.num_workers" if configured is not None else f"automatic, {usable_cpus()} usable CPU(s)"
    return f"{workers} per training process ({how})"


def _model_line(module: L.LightningModule | None) -> str:
    if module is None:
        return "not built (see the error below)"
    params = sum(p.numel() for p in module.parameters())
    trainable = sum(p.numel() for p in module.parameters() if p.requires_grad)
    return f"{type(module).__name__}, {_count(params)} parameters ({_count(trainable)} trainable)"


def startup_summary(
    cfg: DictConfig,
    trainer: L.Trainer,
    module: L.LightningModule | None,
    batching: Batching,
    run_dir: Path,
    resume_from: Path | None,
) -> str:
    """`module` None: the stage failed to build; the block still says what was asked for."""
    strategy = type(trainer.strategy).__name__
    kind = type(trainer.accelerator).__name__.removesuffix("Accelerator").lower()
    rows = [
        ("stage", str(cfg.stage)),
        ("model", _model_line(module)),
        ("data", _data_line(str(cfg.data.shards))),
        (
            "devices",
            f"{trainer.num_devices} {kind} device(s) x {trainer.num_nodes} node(s) = world size "
            f"{batching.world_size}, {strategy}",
        ),
        ("loader workers", _workers_line(cfg.data.num_workers, trainer.num_devices)),
        ("batch", batching.describe(int(cfg.data.batch_size), bool(cfg.data.batch_per_device)).removeprefix("batch: ")),
        ("precision", str(trainer.precision)),
        (
            "schedule",
            f"{cfg.trainer.max_steps:,} steps, validation every {cfg.trainer.val_every_steps:,}, "
            f"checkpoint every {cfg.trainer.checkpoint_every_steps:,}",
        ),
        ("run folder", str(run_dir)),
        ("resume", str(resume_from) if resume_from else "no (fresh start)"),
    ]
    # `name: value` lines, unpadded, so each reads (and greps) on its own.
    return "\n".join(["mgpt-train run:"] + [f"  {name}: {value}" for name, value in rows])
