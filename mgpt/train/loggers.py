"""Experiment loggers from config: CSV (default, no account), TensorBoard, or W&B, each given the
run's hyperparameters (mgpt.train.hparams) before training starts.

A resumed run keeps its CSV history: rows up to the checkpoint's step stay in `logs/metrics.csv`
and the resumed steps are appended (Lightning's CSV logger deletes the file when its folder exists).

W&B falls back to offline mode when there is no API key or no network, so a run never waits on
the 90 s init timeout or fails for want of an account. Its folder, project and entity follow
WANDB_DIR / WANDB_PROJECT / WANDB_ENTITY unless the config names them.
"""

from __future__ import annotations

import csv
import os
import socket
from pathlib import Path
from typing import Any

from lightning.fabric.loggers.logger import rank_zero_experiment
from lightning.pytorch.loggers import CSVLogger, Logger, TensorBoardLogger, WandbLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter

from mgpt.checkpoint.folders import checkpoint_step
from mgpt.train.hparams import flatten

TENSORBOARD_MISSING = "logger kind tensorboard needs the tensorboard package: pip install 'mgpt[tensorboard]'"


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


def _tensorboard_installed() -> bool:
    for name in ("tensorboard", "tensorboardX"):
        try:
            __import__(name)
            return True
        except ImportError:
            continue
    return False


def _wandb_logger(run_dir: Path, project: str | None, entity: str | None, group: str | None, run_name: str) -> Logger:
    save_dir = Path(os.environ.get("WANDB_DIR") or run_dir)
    save_dir.mkdir(parents=True, exist_ok=True)
    # The run id is derived from the run folder, so a resumed run continues the same W&B run.
    run_id = "".join(c if c.isalnum() else "-" for c in str(run_dir.resolve()))[-120:]
    return WandbLogger(
        project=project or os.environ.get("WANDB_PROJECT") or "mgpt",
        entity=entity or os.environ.get("WANDB_ENTITY") or None,
        group=group,
        name=run_name,
        id=run_id,
        resume="allow",
        save_dir=str(save_dir),
        offline=(wandb_mode() == "offline"),
    )


class _ResumedWriter(ExperimentWriter):
    """Lightning's CSV writer, keeping the rows of the steps a resumed run does not repeat.

    Lightning offers no append mode: its writer removes metrics.csv when the log folder is not
    empty (`_check_log_dir_exists`), so a preempted run would lose every metric it logged before
    the preemption. This writer keeps the rows logged at or before the checkpoint's step (the
    steps after it are trained again and log again) and the file's columns, then lets Lightning
    append as it does within one run."""

    def __init__(self, log_dir: str, resumed_step: int | None) -> None:
        self._resumed_step = resumed_step
        super().__init__(log_dir=log_dir)

    def _check_log_dir_exists(self) -> None:
        if not os.path.isfile(self.metrics_file_path):
            return
        with open(self.metrics_file_path, newline="") as file:
            reader = csv.DictReader(file)
            columns = list(reader.fieldnames or [])
            rows = [row for row in reader if self._keeps(row)]
        with open(self.metrics_file_path, "w", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=columns)
            writer.writeheader()
            writer.writerows(rows)
        self.metrics_keys = columns

    def _keeps(self, row: dict[str, str]) -> bool:
        if self._resumed_step is None:  # a checkpoint folder without a step in its name: keep all
            return True
        try:
            return int(float(row.get("step") or 0)) <= self._resumed_step
        except ValueError:
            return True


class ResumableCSVLogger(CSVLogger):
    """`CSVLogger` that appends to a resumed run's metrics.csv instead of starting it over."""

    def __init__(self, save_dir: str, resumed_step: int | None) -> None:
        super().__init__(save_dir=save_dir, name="logs", version="")
        self._resumed_step = resumed_step

    @property
    @rank_zero_experiment
    def experiment(self) -> ExperimentWriter:
        if self._experiment is None:
            os.makedirs(self.root_dir, exist_ok=True)
            self._experiment = _ResumedWriter(self.log_dir, self._resumed_step)
        return self._experiment


def build_loggers(
    kinds: list[str],
    run_dir: Path,
    project: str | None,
    group: str | None,
    run_name: str,
    entity: str | None = None,
    resumed_from: Path | None = None,
) -> list[Logger]:
    """The run's loggers; a run resumed from a checkpoint keeps its CSV history up to that step."""
    loggers: list[Logger] = []
    for kind in dict.fromkeys(str(k) for k in kinds):  # each kind once, in order
        if kind == "csv":
            if resumed_from is not None:
                loggers.append(ResumableCSVLogger(save_dir=str(run_dir), resumed_step=checkpoint_step(resumed_from)))
            else:
                loggers.append(CSVLogger(save_dir=str(run_dir), name="logs", version=""))
        elif kind == "tensorboard":
            if not _tensorboard_installed():
                raise ValueError(TENSORBOARD_MISSING)

            loggers.append(TensorBoardLogger(save_dir=str(run_dir), name="tb", version=""))
        elif kind == "wandb":
            loggers.append(_wandb_logger(run_dir, project, entity, group, run_name))
        else:
            raise ValueError(f"unknown logger kind {kind!r}; use csv, tensorboard or wandb")
    return loggers


def log_hyperparameters(loggers: list[Logger], params: dict[str, Any]) -> None:
    """Give every logger the run's hyperparameters (rank zero only: Logger methods are rank-zero)."""
    for logger in loggers:
        logger.log_hyperparams(flatten(params) if isinstance(logger, WandbLogger) else params)


def finish_loggers(loggers: list[Logger]) -> None:
    """End the W&B run when training ends, so its files are complete when `fit` returns (Lightning
    leaves it open for notebooks; a CLI run would only close it at interpreter exit)."""
    for logger in loggers:
        if isinstance(logger, WandbLogger) and logger._experiment is not None:
            logger.experiment.finish()
