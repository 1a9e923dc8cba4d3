"""Helpers of the tokenizer-stage tests: tiny shard sets and tiny training runs."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from hydra import compose, initialize_config_dir

from data_pipelines.build_motion_shards import main as build_motion_shards_main
from mgpt.data.procedural import ProceduralConfig, build_folder
from mgpt.train.app import CONF_DIR

# Smaller than the tiny preset (one residual block, 32 channels): a few hundred CPU steps learn.
SMALL_VQ = [
    "model/vq=tiny",
    "model.vq.width=32",
    "model.vq.depth=1",
    "model.vq.code_dim=32",
    "model.vq.codebook_size=64",
]
QUIET = ["trainer.enable_progress_bar=false", "data.num_workers=0", "trainer.checkpoint_every_steps=0"]


def procedural_shards(
    root: Path, num_motions: int, mirror: bool = False, shards_per_split: int | None = None, **procedural: Any
) -> Path:
    """Procedural motions (HumanML3D layout, in root/raw; `procedural` sets other ProceduralConfig
    fields) -> motion shards with train/val/test splits (`shards_per_split` shards each if given)."""
    build_folder(ProceduralConfig(num_motions=num_motions, **procedural), root / "raw")
    args = [
        "--kind",
        "humanml3d",
        "--source",
        str(root / "raw"),
        "--out",
        str(root / "shards"),
        "--option",
        'split=["train","val","test"]',
    ]
    if mirror:
        args.append("--mirror")
    if shards_per_split is not None:
        args += ["--shards-per-split", str(shards_per_split)]
    assert build_motion_shards_main(args) == 0
    return root / "shards"


def compose_vqvae(shards: Path, overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="config", overrides=["stage=vqvae", f"data.shards={shards}", *QUIET, *overrides])


def val_curve(run_dir: Path, name: str = "val/mpjpe") -> list[tuple[int, float]]:
    """(step, value) of every logged validation, from the run's CSV log."""
    with open(run_dir / "logs" / "metrics.csv") as f:
        return [(int(r["step"]), float(r[name])) for r in csv.DictReader(f) if r.get(name)]
