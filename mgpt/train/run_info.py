"""What every run folder records about itself: resolved config, git revision, launch command."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf


def git_revision(cwd: Path | None = None) -> str | None:
    """The commit the code runs from (with a '-dirty' suffix for local changes), or None."""
    cwd = cwd or Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=5)
        if rev.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd, capture_output=True, text=True, timeout=5
        )
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.TimeoutExpired):
        return None


def launch_command() -> list[str]:
    """The command that reproduces this run.

    Normally the process's own argv. A Hydra sweep job is the exception (found by the multirun
    scale-out test): under the submitit launchers argv is submitit's `_submit.py <job folder>`,
    and under the basic launcher it names the whole sweep; there the job is recorded as the app
    with its own overrides and run folder.
    """
    argv = [Path(sys.argv[0]).name, *sys.argv[1:]]
    try:
        hydra_cfg = HydraConfig.get()
    except ValueError:  # not inside a Hydra app (tests, notebooks)
        return argv
    if hydra_cfg.mode != RunMode.MULTIRUN:
        return argv
    return ["mgpt-train", *hydra_cfg.overrides.task, f"hydra.run.dir={hydra_cfg.runtime.output_dir}"]


def sweep_name() -> str | None:
    """Inside a Hydra sweep (`mgpt-train -m ...`): the sweep folder's name, which groups its runs."""
    try:
        hydra_cfg = HydraConfig.get()
    except ValueError:
        return None
    if hydra_cfg.mode != RunMode.MULTIRUN:
        return None
    return f"{Path(hydra_cfg.sweep.dir).parent.name}-{Path(hydra_cfg.sweep.dir).name}"


def write_run_info(run_dir: Path, cfg: DictConfig, extra: dict[str, Any] | None = None) -> None:
    """Write `config.yaml` (resolved) and `run.json` (git revision, command, host, start time)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    info = {
        "command": launch_command(),
        "git_revision": git_revision(),
        "host": socket.gethostname(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "slurm_job_id": os.environ.get("SLURM_JOB_ID"),
        **(extra or {}),
    }
    (run_dir / "run.json").write_text(json.dumps(info, indent=2) + "\n")


def update_run_info(run_dir: Path, extra: dict[str, Any]) -> None:
    """Add what is known only once the stage is built (e.g. how the LM started) to `run.json`."""
    path = run_dir / "run.json"
    info = json.loads(path.read_text()) if path.is_file() else {}
    path.write_text(json.dumps({**info, **extra}, indent=2) + "\n")
