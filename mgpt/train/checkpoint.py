"""Sharded training checkpoints over torch.distributed.checkpoint (DCP): atomic, verified, keep-last-k.

The folder layout, the digests and the safe reader are in mgpt.checkpoint; this module gathers
and restores the model's and optimizers' state dicts under any parallelism.

Atomicity: every rank writes into `step-XXXXXXXX.partial/` and hashes the files it wrote; the
digests are gathered to rank 0, which writes COMPLETE and renames the folder. A crash at any
point before the rename leaves only a `.partial` folder, which `latest_checkpoint` ignores and the
next save of that step replaces.

Loading verifies every file against COMPLETE first (size always, SHA-256 unless turned off), then
reads the tensors with DCP through the restricted reader: nothing in a checkpoint can run code.
Resharding: DCP stores global tensor layouts, so a checkpoint written on N ranks loads on M.
"""

from __future__ import annotations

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

from mgpt.checkpoint.dcp import RecordingWriter, load_state
from mgpt.checkpoint.digests import file_digests, gather_digests, verify_checkpoint, write_complete
from mgpt.checkpoint.folders import (  # noqa: F401 - the names training code and tests use
    COMPLETE_MARKER,
    METADATA_FILE,
    TRAINER_STATE,
    CheckpointError,
    is_complete,
    latest_checkpoint,
    list_checkpoints,
)
from mgpt.checkpoint.torch_file import load_weights_only
from mgpt.devices import rank_world


def _barrier() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.barrier()


def save_sharded(path: Path, model: torch.nn.Module, optimizers: list[torch.optim.Optimizer],
                 trainer_state: dict[str, Any], extra_files: dict[str, str] | None = None) -> None:
    """Collective: every rank calls this with the same `path`."""
    partial = path.with_name(path.name + ".partial")
    rank = rank_world()[0]
    if rank == 0 and partial.exists():
        shutil.rmtree(partial)
    _barrier()
    tensors: dict[str, Any] = {"model": get_model_state_dict(model)}
    for i, opt in enumerate(optimizers):
        tensors[f"optimizer_{i}"] = get_optimizer_state_dict(model, opt)
    writer = RecordingWriter(partial)
    dcp.save(tensors, checkpoint_id=str(partial), storage_writer=writer)
    written = list(writer.written)
    if rank == 0:  # DCP's coordinator (rank 0) writes the metadata; the rest is ours
        torch.save(trainer_state, partial / TRAINER_STATE)
        for name, text in (extra_files or {}).items():
            (partial / name).write_text(text)
        written += [METADATA_FILE, TRAINER_STATE, *(extra_files or {})]
    per_rank = gather_digests(file_digests(partial, written, rank))
    if rank == 0:
        write_complete(partial, per_rank)
        if path.exists():
            shutil.rmtree(path)
        partial.rename(path)
    _barrier()


def _open(path: Path, verify_sha256: bool) -> None:
    if not is_complete(path):
        raise CheckpointError(f"{path} is not a complete checkpoint (no {COMPLETE_MARKER} marker)")
    verify_checkpoint(path, sha256=verify_sha256)


def load_sharded(path: Path, model: torch.nn.Module, optimizers: list[torch.optim.Optimizer],
                 strict: bool = True, verify_sha256: bool = True) -> dict[str, Any]:
    """Collective: verify, load model/optimizer tensors in place (any world size); return the trainer state."""
    _open(path, verify_sha256)
    model_state = {"model": get_model_state_dict(model)}
    load_state(model_state, path)
    set_model_state_dict(model, model_state["model"], options=StateDictOptions(strict=strict))
    for i, opt in enumerate(optimizers):
        opt_state = {f"optimizer_{i}": get_optimizer_state_dict(model, opt)}
        load_state(opt_state, path)
        set_optimizer_state_dict(model, opt, optim_state_dict=opt_state[f"optimizer_{i}"])
    return load_weights_only(path / TRAINER_STATE)


def load_model_weights(path: Path, model: torch.nn.Module, strict: bool = True, verify_sha256: bool = True) -> None:
    """Verify, then load only the model tensors of a sharded checkpoint into an unwrapped model (one process)."""
    _open(path, verify_sha256)
    state = {"model": model.state_dict()}
    load_state(state, path)
    model.load_state_dict(state["model"], strict=strict)


def prune(folder: Path, keep_last: int) -> None:
    for old in list_checkpoints(folder)[:-keep_last] if keep_last > 0 else []:
        shutil.rmtree(old, ignore_errors=True)
