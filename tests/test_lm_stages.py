"""End to end: `stage=pretrain` then `stage=instruct` through mgpt.train.run.run on tiny token
shards written here, with the shipped Hydra configs (trainer=cpu, model/lm=tiny)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from lm_stage_fakes import tiny_token_set
from torch.distributed.checkpoint.format_utils import dcp_to_torch_save

import mgpt.train.app  # noqa: F401  (registers the structured base config)
from data_pipelines.build_instruction_pairs import main as build_pairs_main
from mgpt.lm.stage_config import PRETRAIN_OBJECTIVES
from mgpt.lm.templates import task_names
from mgpt.lm.vocab import MotionVocab
from mgpt.stages import instruct
from mgpt.stages.lm_setup import InitFromError
from mgpt.train.run import run

CONF = Path(__file__).resolve().parents[1] / "mgpt" / "conf"
BATCH = 8


def _cfg(stage: str, tokens: Path, *overrides: str):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(
            config_name="config",
            overrides=[
                f"stage={stage}",
                "trainer=cpu",
                "model/lm=tiny",
                f"data.shards={tokens}",
                f"data.batch_size={BATCH}",
                "data.num_workers=0",
                "trainer.log_every_steps=1",
                "trainer.enable_progress_bar=false",
                "optim.warmup_steps=0",
                "optim.lr=3e-3",
                "model.lm.text_vocab_size=300",
                "model.lm.dropout_rate=0.0",
                "trainer.limit_val_batches=4",
                *overrides,
            ],
        )
    GlobalHydra.instance().clear()
    return cfg


def _metrics(run_dir: Path) -> list[dict[str, float]]:
    with open(run_dir / "logs" / "metrics.csv") as f:
        return [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(f)]


def _column(rows, key):
    return [r[key] for r in rows if key in r]


@pytest.fixture(scope="module")
def tokens(tmp_path_factory) -> Path:
    # As many train motions as the batch holds: every step sees the same motions again.
    return tiny_token_set(tmp_path_factory.mktemp("tokens"), train=BATCH, val=3)


@pytest.fixture(scope="module")
def pretrained(tokens, tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("pretrain")
    summary = run(_cfg("pretrain", tokens, "trainer.max_steps=14", "trainer.val_every_steps=14"), run_dir=run_dir)
    assert summary["steps"] == 14
    return run_dir


def test_pretrain_loss_is_finite_decreasing_and_reported_per_objective(pretrained):
    rows = _metrics(pretrained)
    losses = _column(rows, "train/loss")
    assert len(losses) == 14 and all(math.isfinite(x) for x in losses)
    assert sum(losses[-3:]) / 3 < sum(losses[:3]) / 3 - 0.5
    for name in PRETRAIN_OBJECTIVES:
        values = _column(rows, f"train/loss_{name}")
        assert values and all(math.isfinite(v) for v in values), name
        assert math.isfinite(_column(rows, f"val/loss_{name}")[-1])
    ckpt = pretrained / "checkpoints" / "step-00000014"
    assert MotionVocab.from_pretrained(ckpt).codebook_size == 32


def test_pretrain_resumes_with_the_rebuilt_vocabulary(tokens, pretrained, tmp_path):
    cfg = _cfg(
        "pretrain",
        tokens,
        "trainer.max_steps=16",
        "trainer.val_every_steps=100",
        f"resume={pretrained / 'checkpoints' / 'step-00000014'}",
    )
    summary = run(cfg, run_dir=tmp_path)
    assert summary["steps"] == 16 and math.isfinite(summary["metrics"]["train/loss"])


def test_instruct_starts_from_the_pretrained_checkpoint(tokens, pretrained, tmp_path):
    ckpt = pretrained / "checkpoints" / "step-00000014"
    cfg = _cfg(
        "instruct",
        tokens,
        f"init_from={ckpt}",
        "trainer.max_steps=6",
        "trainer.val_every_steps=6",
        "trainer.log_every_steps=3",
    )
    module, _ = instruct.build(cfg)
    dcp_to_torch_save(str(ckpt), str(tmp_path / "w.pt"))
    saved = torch.load(tmp_path / "w.pt", weights_only=True)["model"]
    assert torch.equal(module.state_dict()["model.shared.weight"], saved["model.shared.weight"])
    summary = run(cfg, run_dir=tmp_path / "run")
    rows = _metrics(tmp_path / "run")
    assert summary["steps"] == 6
    assert len(_column(rows, "train/loss")) == 2 and all(math.isfinite(x) for x in _column(rows, "train/loss"))
    # The per-task losses are logged on the steps Lightning writes, and only there.
    per_task = [r for r in rows if any(k.startswith("train/loss_") for k in r)]
    assert per_task and all("train/loss" in r for r in per_task)
    # Validation reports every task (each val motion serves all of them).
    for task in task_names():
        assert math.isfinite(_column(rows, f"val/loss_{task}")[-1]), task


def test_instruct_starts_from_an_exported_bundle_folder(tokens, pretrained, tmp_path):
    ckpt = pretrained / "checkpoints" / "step-00000014"
    cfg = _cfg("instruct", tokens, f"init_from={ckpt}", "trainer.max_steps=1")
    trained, _ = instruct.build(cfg)
    # An exported bundle keeps the LM as a transformers folder with the vocabulary under lm/.
    trained.model.save_pretrained(str(tmp_path / "bundle" / "lm"))
    trained.vocab.save_pretrained(tmp_path / "bundle" / "lm")
    module, _ = instruct.build(_cfg("instruct", tokens, f"init_from={tmp_path / 'bundle'}", "trainer.max_steps=1"))
    for key, value in trained.state_dict().items():
        assert torch.equal(module.state_dict()[key], value), key
    with pytest.raises(InitFromError, match="neither a complete checkpoint"):
        instruct.build(_cfg("instruct", tokens, f"init_from={tmp_path}", "trainer.max_steps=1"))


def test_instruct_from_pair_shards_restricted_to_one_task(tokens, pretrained, tmp_path):
    args = ["--tokens", str(tokens), "--draws-per-motion", "4", "--seed", "3", "--tasks", "t2m", "m2t"]
    assert build_pairs_main([*args, "--out", str(tmp_path / "a")]) == 0
    assert build_pairs_main([*args, "--out", str(tmp_path / "b")]) == 0
    tars = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*.tar"))
    assert tars and all((tmp_path / "a" / t).read_bytes() == (tmp_path / "b" / t).read_bytes() for t in tars)
    ckpt = pretrained / "checkpoints" / "step-00000014"
    cfg = _cfg(
        "instruct",
        tokens,
        f"init_from={ckpt}",
        f"instruct.pairs={tmp_path / 'a'}",
        "data.tasks=[t2m]",
        "trainer.max_steps=3",
        "trainer.val_every_steps=3",
    )
    run(cfg, run_dir=tmp_path / "run")
    rows = _metrics(tmp_path / "run")
    per_task = {k for r in rows for k in r if k.startswith("train/loss_")}
    assert per_task == {"train/loss_t2m"}
    assert all(math.isfinite(x) for x in _column(rows, "train/loss_t2m"))


def test_a_resume_inside_a_length_pool_trains_on_the_uninterrupted_batches(tokens, tmp_path):
    # 4 batches per pool: the checkpoint at step 6 falls inside the second pool. A constant learning
    # rate, so that a run of 6 steps has the schedule of the first 6 of 9.
    common = (
        "data.length_pool_batches=4",
        "optim.min_lr_ratio=1.0",
        "trainer.val_every_steps=100",
        "trainer.checkpoint_every_steps=6",
    )
    whole = tmp_path / "whole"
    run(_cfg("pretrain", tokens, *common, "trainer.max_steps=9"), run_dir=whole)
    part = tmp_path / "part"
    run(_cfg("pretrain", tokens, *common, "trainer.max_steps=6"), run_dir=part)
    resumed = tmp_path / "resumed"
    resume = f"resume={part / 'checkpoints' / 'step-00000006'}"
    run(_cfg("pretrain", tokens, *common, "trainer.max_steps=9", resume), run_dir=resumed)
    after_resume = [r["train/loss"] for r in _metrics(resumed) if "train/loss" in r and r["step"] >= 6]
    uninterrupted = [r["train/loss"] for r in _metrics(whole) if "train/loss" in r and r["step"] >= 6]
    assert len(after_resume) == 3 and after_resume == pytest.approx(uninterrupted, rel=1e-5)
