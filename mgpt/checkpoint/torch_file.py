"""Single `torch.save` files (a checkpoint's trainer state, the official T2M evaluator's
`finest.tar`), loaded with `torch.load(weights_only=True)`: tensors and plain data only."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import torch

from mgpt.checkpoint.folders import CheckpointError


def _first_line(err: BaseException) -> str:
    return (str(err).strip().splitlines() or [type(err).__name__])[0]


def load_weights_only(path: str | Path) -> Any:
    """The content of a torch file on the CPU; CheckpointError (one line) for anything else."""
    path = Path(path)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise CheckpointError(
            f"{path} holds objects other than tensors and plain data (or is not a torch file); "
            f"it is not loaded, since loading them could run code: {_first_line(err)}"
        ) from None
    except (OSError, RuntimeError, EOFError, ValueError, KeyError) as err:
        raise CheckpointError(f"{path} is not a readable torch file: {_first_line(err)}") from None
