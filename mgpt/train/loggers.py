"""Experiment loggers from config: CSV (default, no account), TensorBoard, or W&B.

W&B falls back to offline mode when there is no API key or no network, so a run never waits on
the 90 s init timeout or fails for want of an account.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

from lightning.pytorch.loggers import CSVLogger, Logger


def _wandb_reachable(host: str = "api.wandb.ai", port: int = 443, timeout: float = 2.0) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def wandb_mode() -> str:
    """'online' only with an API key and a reachable server; otherwise 'offline' (or what WANDB_MODE says)."""
    if os.environ.get("WANDB_MODE"):
        return os.environ["WANDB_MODE"]
    has_key = bool(os.environ.get("WANDB_API_KEY")) or (Path.home() / ".netrc").is_file()
    return "online" if has_key and _wandb_reachable() else "offline"


def build_loggers(kind: str, run_dir: Path, project: str, group: str | None, run_name: str) -> list[Logger]:
    kinds = [k.strip() for k in kind.split(",") if k.strip()]
    loggers: list[Logger] = []
    for k in kinds:
        if k == "csv":
            loggers.append(CSVLogger(save_dir=str(run_dir), name="logs", version=""))
        elif k == "tensorboard":
            from lightning.pytorch.loggers import TensorBoardLogger

            loggers.append(TensorBoardLogger(save_dir=str(run_dir), name="tb", version=""))
        elif k == "wandb":
            from lightning.pytorch.loggers import WandbLogger

            mode = wandb_mode()
            # The run id is derived from the run folder, so a resumed run continues the same W&B run.
            run_id = "".join(c if c.isalnum() else "-" for c in str(run_dir.resolve()))[-120:]
            loggers.append(
                WandbLogger(project=project, group=group, name=run_name, id=run_id, resume="allow",
                            save_dir=str(run_dir), offline=(mode == "offline"))
            )
        else:
            raise ValueError(f"unknown logger kind {k!r}; use csv, tensorboard or wandb")
    return loggers
