"""Shared fixtures. Tests that need the real data in ../shared/data skip when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]

# Tests run on 2 cores next to each other; one thread per process keeps them from thrashing.
torch.set_num_threads(1)


def _shared_data_dir() -> Path:
    env = os.environ.get("MGPT_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real data (HumanML3D clips, KIT-ML annotations, BVH, GloVe); skip if absent."""
    path = _shared_data_dir()
    if not path.is_dir():
        pytest.skip(f"real data folder {path} is absent (set MGPT_SHARED_DATA to use another)")
    return path
