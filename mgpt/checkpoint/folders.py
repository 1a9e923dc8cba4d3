"""The layout of one checkpoint folder, and finding the newest complete one.

    <run>/checkpoints/step-00001000/
        *.distcp + .metadata   tensors and the DCP index (torch.distributed.checkpoint)
        trainer_state.pt       everything else the trainer keeps (weights-only torch.save)
        config.yaml, ...       files the run adds (its resolved config, tokenizer.json, ...)
        COMPLETE               written last: the size and SHA-256 of every file above

A folder without COMPLETE is an interrupted save and is never read.
"""

from __future__ import annotations

import re
from pathlib import Path

COMPLETE_MARKER = "COMPLETE"
METADATA_FILE = ".metadata"
TRAINER_STATE = "trainer_state.pt"
_STEP_DIR = re.compile(r"^step-(\d{8})$")


class CheckpointError(ValueError):
    """A checkpoint that must not or cannot be read: interrupted, damaged (a file's size or
    SHA-256 differs from COMPLETE), or holding objects whose loading could run code."""


def step_dir_name(step: int) -> str:
    return f"step-{step:08d}"


def checkpoint_step(path: Path) -> int | None:
    """The training step a checkpoint folder was written at, from its name (None for another name)."""
    match = _STEP_DIR.match(Path(path).name)
    return int(match.group(1)) if match else None


def is_complete(path: Path) -> bool:
    return path.is_dir() and (path / COMPLETE_MARKER).is_file()


def list_checkpoints(folder: Path) -> list[Path]:
    """Complete checkpoints in `folder`, oldest first."""
    if not folder.is_dir():
        return []
    found = [p for p in folder.iterdir() if checkpoint_step(p) is not None and is_complete(p)]
    return sorted(found, key=checkpoint_step)


def latest_checkpoint(folder: Path) -> Path | None:
    ckpts = list_checkpoints(folder)
    return ckpts[-1] if ckpts else None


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
