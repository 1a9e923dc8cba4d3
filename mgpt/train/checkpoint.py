"""Sharded checkpoints over torch.distributed.checkpoint (DCP), atomic, with keep-last-k.

Layout of one checkpoint folder `step-00001000/`:
  *.distcp + .metadata   model and optimizer tensors, each rank writing its part (DCP)
  trainer_state.pt       everything else Lightning keeps (loops, schedulers, callbacks: data
                         position, step), saved by rank 0, loaded with weights_only=True
  config.yaml            the resolved run config (when the run recorded one)
  COMPLETE               written last; a folder without it is an interrupted save

Atomicity: every rank writes into `step-XXXXXXXX.partial/`; after a barrier rank 0 writes COMPLETE
and renames the folder. A crash at any point before the rename leaves only a `.partial` folder,
which `latest_checkpoint` ignores and the next save of that step replaces.

Resharding: DCP stores global tensor layouts, so a checkpoint written on N ranks loads on M.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
import torch.distributed.checkpoint as dcp
from torch.distributed.checkpoint.state_dict import (
    StateDictOptions,
    get_model_state_dict,
    get_optimizer_state_dict,
    set_model_state_dict,
    set_optimizer_state_dict,
)

COMPLETE_MARKER = "COMPLETE"
TRAINER_STATE = "trainer_state.pt"
_STEP_DIR = re.compile(r"^step-(\d{8})$")


class CheckpointError(RuntimeError):
    pass


def step_dir_name(step: int) -> str:
    return f"step-{step:08d}"


def is_complete(path: Path) -> bool:
    return path.is_dir() and (path / COMPLETE_MARKER).is_file()


def list_checkpoints(folder: Path) -> list[Path]:
    """Complete checkpoints in `folder`, oldest first."""
    if not folder.is_dir():
        return []
    found = [p for p in folder.iterdir() if _STEP_DIR.match(p.name) and is_complete(p)]
    return sorted(found, key=lambda p: int(_STEP_DIR.match(p.name).group(1)))


def latest_checkpoint(folder: Path) -> Path | None:
    ckpts = list_checkpoints(folder)
    return ckpts[-1] if ckpts else None


def _rank() -> int:
    return dist.get_rank() if dist.is_available() and dist.is_initialized() else 0


def _barrier() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.barrier()


def save_sharded(path: Path, model: torch.nn.Module, optimizers: list[torch.optim.Optimizer],
                 trainer_state: dict[str, Any], extra_files: dict[str, str] | None = None) -> None:
    """Collective: every rank calls this with the same `path`."""
    partial = path.with_name(path.name + ".partial")
    if _rank() == 0 and partial.exists():
        shutil.rmtree(partial)
    _barrier()
    tensors: dict[str, Any] = {"model": get_model_state_dict(model)}
    for i, opt in enumerate(optimizers):
        tensors[f"optimizer_{i}"] = get_optimizer_state_dict(model, opt)
    dcp.save(tensors, checkpoint_id=str(partial))
    if _rank() == 0:
        torch.save(trainer_state, partial / TRAINER_STATE)
        for name, text in (extra_files or {}).items():
            (partial / name).write_text(text)
    _barrier()
    if _rank() == 0:
        (partial / COMPLETE_MARKER).write_text("ok\n")
        if path.exists():
            shutil.rmtree(path)
        partial.rename(path)
    _barrier()


def load_sharded(path: Path, model: torch.nn.Module, optimizers: list[torch.optim.Optimizer],
                 strict: bool = True) -> dict[str, Any]:
    """Collective: load model/optimizer tensors in place (any world size); return the trainer state."""
    if not is_complete(path):
        raise CheckpointError(f"{path} is not a complete checkpoint (no {COMPLETE_MARKER} marker)")
    model_state = {"model": get_model_state_dict(model)}
    dcp.load(model_state, checkpoint_id=str(path))
    set_model_state_dict(model, model_state["model"], options=StateDictOptions(strict=strict))
    for i, opt in enumerate(optimizers):
        opt_state = {f"optimizer_{i}": get_optimizer_state_dict(model, opt)}
        dcp.load(opt_state, checkpoint_id=str(path))
        set_optimizer_state_dict(model, opt, optim_state_dict=opt_state[f"optimizer_{i}"])
    return torch.load(path / TRAINER_STATE, weights_only=True)


def load_model_weights(path: Path, model: torch.nn.Module, strict: bool = True) -> None:
    """Load only the model tensors of a sharded checkpoint into an unwrapped model (one process)."""
    if not is_complete(path):
        raise CheckpointError(f"{path} is not a complete checkpoint (no {COMPLETE_MARKER} marker)")
    state = {"model": model.state_dict()}
    dcp.load(state, checkpoint_id=str(path))
    model.load_state_dict(state["model"], strict=strict)


def prune(folder: Path, keep_last: int) -> None:
    for old in list_checkpoints(folder)[:-keep_last] if keep_last > 0 else []:
        shutil.rmtree(old, ignore_errors=True)


def find_checkpoint(path: str | Path) -> Path | None:
    """The complete checkpoint `path` names: itself, or the newest one inside it or inside its
    `checkpoints/` folder (so a run folder works wherever a checkpoint is asked for)."""
    path = Path(path)
    if is_complete(path):
        return path
    for folder in (path, path / "checkpoints"):
        newest = latest_checkpoint(folder)
        if newest is not None:
            return newest
    return None
