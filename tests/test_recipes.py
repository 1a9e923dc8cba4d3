"""The paper's per-size recipes (its Table 14) as `recipe=paper-small|paper-base|paper-large`."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

import mgpt.train.app  # noqa: F401  (registers the structured base config)
from mgpt.train.app import CONF_DIR
from mgpt.train.batching import resolve_batching

# Table 14: backbone, batch, pre-training iterations and lr, instruction-tuning iterations and lr.
TABLE_14 = {
    "paper-small": ("flan-t5-small", 64, 300_000, 2e-4, 200_000, 1e-4),
    "paper-base": ("flan-t5-base", 16, 300_000, 2e-4, 300_000, 1e-4),
    "paper-large": ("flan-t5-large", 4, 300_000, 2e-4, 400_000, 1e-4),
}


def _compose(*overrides: str):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=list(overrides))
    GlobalHydra.instance().clear()
    return OmegaConf.to_container(cfg, resolve=True)


@pytest.mark.parametrize("recipe", list(TABLE_14))
def test_each_recipe_gives_both_lm_stages_table_14(recipe):
    preset, batch, pre_steps, pre_lr, inst_steps, inst_lr = TABLE_14[recipe]
    for stage, steps, lr in (("pretrain", pre_steps, pre_lr), ("instruct", inst_steps, inst_lr)):
        cfg = _compose(f"recipe={recipe}", f"stage={stage}")
        assert cfg["model"]["lm"]["preset"] == preset
        assert (cfg["model"]["vq"]["codebook_size"], cfg["model"]["vq"]["code_dim"]) == (512, 512)
        assert cfg["data"]["batch_size"] == batch and cfg["data"]["batch_per_device"] is True
        assert (cfg["trainer"]["max_steps"], cfg["optim"]["lr"]) == (steps, lr), (recipe, stage)
        assert cfg["recipe"]["name"] == recipe


def test_the_recipe_values_are_the_lm_stages_defaults_and_the_command_line_wins():
    plain = _compose("stage=instruct")
    assert (plain["data"]["batch_size"], plain["trainer"]["max_steps"], plain["optim"]["lr"]) == (16, 300_000, 1e-4)
    assert plain["model"]["lm"]["preset"] == "tiny"  # the recipe's presets come with recipe= only
    mine = _compose("recipe=paper-large", "stage=pretrain", "trainer.max_steps=10", "data.batch_size=2")
    assert (mine["trainer"]["max_steps"], mine["data"]["batch_size"], mine["optim"]["lr"]) == (10, 2, 2e-4)
    # The other stages keep their own (global) batch.
    vq = _compose("recipe=paper-base", "stage=vqvae")
    assert vq["data"]["batch_size"] == 256 and vq["data"]["batch_per_device"] is False


def test_cfg_job_shows_table_14():
    done = subprocess.run(
        [sys.executable, "-m", "mgpt.train.app", "recipe=paper-base", "--cfg", "job"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    cfg = yaml.safe_load(done.stdout)
    assert cfg["recipe"] == {
        "name": "paper-base",
        "batch_size": 16,
        "pretrain": {"max_steps": 300000, "lr": 0.0002},
        "instruct": {"max_steps": 300000, "lr": 0.0001},
    }
    assert cfg["model"]["lm"]["preset"] == "flan-t5-base" and cfg["model"]["vq"]["preset"] == "base"


def test_a_per_device_batch_grows_with_the_gpus_and_says_so():
    # The paper's base recipe on its 8 GPUs, and on 64 with 8 samples per forward pass.
    eight = resolve_batching(16, 8, per_device=True)
    assert (eight.global_batch, eight.micro_batch, eight.accumulate) == (128, 16, 1)
    capped = resolve_batching(16, 64, max_micro_batch=8, per_device=True)
    assert (capped.global_batch, capped.micro_batch, capped.accumulate) == (1024, 8, 2)
    assert capped.describe(16, True) == (
        "batch: data.batch_size=16 (per device) -> global batch 1024 = 8 per device "
        "x 64 device(s) x 2 accumulation step(s)"
    )
    assert resolve_batching(256, 8).global_batch == 256  # the default: a global batch
