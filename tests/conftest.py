"""Shared fixtures. Tests that need the real data in ../shared/data skip when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]

# Tests run on 2 cores next to each other; one thread per process keeps them from thrashing.
torch.set_num_threads(1)


# The xdist workers (pyproject addopts) take whole files in collection order; these files run for a
# minute or more each (measured), so they go first and the workers finish at about the same time.
HEAVY_FIRST = (
    "test_scaleout.py",
    "test_lm_quality.py",
    "test_checkpoint_resume.py",
    "test_evaluator_stage.py",
    "test_quickstart.py",
    "test_remote_shards.py",
    "test_vqvae_stage.py",
    "test_sweep_report.py",
    "test_flan_start.py",
    "test_evaluate_cli.py",
    "test_logs.py",
    "test_gpu_check.py",
    "test_packaging.py",
    "test_cli.py",
)


def pytest_collection_modifyitems(config, items) -> None:
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the others keep their order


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
