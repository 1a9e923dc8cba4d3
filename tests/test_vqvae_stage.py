"""stage=vqvae: the tokenizer trains (procedural data and a HumanML3D-layout folder), validates on
whole motions, and its data stream is resumable."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from vq_testing import SMALL_VQ, compose_vqvae, procedural_shards, val_curve

from data_pipelines.build_motion_shards import main as build_motion_shards_main
from mgpt.checkpoint.folders import latest_checkpoint
from mgpt.data.config import DataConfig
from mgpt.data.loader import ShardSet
from mgpt.data.schema import decode_motion_sample
from mgpt.eval.metrics import CodeUsage
from mgpt.motion.normalizer import Normalizer
from mgpt.stages.vqvae_data import tokenizer_datamodule
from mgpt.stages.vqvae_eval import ReconstructionMetrics
from mgpt.train.run import run
from mgpt.vq.checkpoint import TOKENIZER_FILE, load_tokenizer

VAL_KEYS = ("val/mpjpe", "val/pa_mpjpe", "val/accl", "val/perplexity", "val/used_codes")


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return procedural_shards(tmp_path_factory.mktemp("procedural"), num_motions=128)


def test_tiny_tokenizer_halves_its_reconstruction_error(shards, tmp_path):
    cfg = compose_vqvae(
        shards,
        [
            *SMALL_VQ,
            "data.batch_size=16",
            "trainer.max_steps=300",
            "trainer.val_every_steps=100",
            "trainer.log_every_steps=50",
            "optim.lr=2e-3",
            "optim.warmup_steps=20",
        ],
    )
    summary = run(cfg, tmp_path)
    curve = val_curve(tmp_path)
    # The first validation follows the first optimizer step (logged as step 0, Lightning's count).
    assert curve[0][0] == 0 and len(curve) == 4
    first, last = curve[0][1], curve[-1][1]
    print(f"val/mpjpe: {first:.1f} mm after step 1 -> {last:.1f} mm after 300 steps")
    assert last <= 0.5 * first
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["steps"] == 300 and all(math.isfinite(saved["metrics"][k]) for k in VAL_KEYS)
    assert saved["metrics"]["val/mpjpe"] == pytest.approx(last, rel=1e-5)
    assert 1 <= saved["metrics"]["val/used_codes"] <= 64
    assert 1.0 <= saved["metrics"]["val/perplexity"] <= saved["metrics"]["val/used_codes"] + 1e-3
    media = sorted(p.name for p in (tmp_path / "media").iterdir())
    assert "step-00000001_code_usage.png" in media and "step-00000300_reconstruction.png" in media
    description = json.loads((latest_checkpoint(tmp_path / "checkpoints") / TOKENIZER_FILE).read_text())
    assert description["vq"]["codebook_size"] == 64 and len(description["normalizer"]["mean"]) == 263
    assert summary["metrics"]["val/mpjpe"] == pytest.approx(last, rel=1e-5)


def test_trains_on_a_humanml3d_layout_folder(shared_data, tmp_path):
    """The two real clips (and their mirrors) in 64-frame windows; validated on the same clips whole."""
    out = tmp_path / "shards"
    args = ["--kind", "humanml3d", "--source", str(shared_data / "humanml3d_mini"), "--out", str(out), "--mirror"]
    assert build_motion_shards_main(args) == 0
    cfg = compose_vqvae(
        out,
        [
            *SMALL_VQ,
            "data.batch_size=4",
            "data.val_split=train",
            "trainer.max_steps=6",
            "trainer.val_every_steps=3",
            "trainer.log_every_steps=3",
        ],
    )
    assert cfg.data.window == 64
    dm = tokenizer_datamodule(cfg.data, ShardSet(out))
    batch = next(iter(dm.train_dataloader()))
    assert batch["features"].shape == (4, 64, 263)
    summary = run(cfg, tmp_path / "run")
    assert summary["steps"] == 6
    assert all(math.isfinite(summary["metrics"][k]) for k in VAL_KEYS)
    assert [step for step, _ in val_curve(tmp_path / "run")] == [0, 2, 5]


def test_windows_depend_only_on_seed_index_and_epoch_and_resume_exactly(shards):
    def datamodule(seed):
        return tokenizer_datamodule(
            DataConfig(shards=str(shards), window=16, batch_size=4, num_workers=0, seed=seed), ShardSet(shards)
        )

    dm = datamodule(5)
    train = dm.train_set
    long_one = int(np.argmax([decode_motion_sample(train.shards.raw(i)).meta.num_frames for i in range(len(train))]))
    assert np.array_equal(train[(long_one, 0)]["features"], train[(long_one, 0)]["features"])
    draws = {train[(long_one, epoch)]["features"].tobytes() for epoch in range(6)}
    assert len(draws) > 1  # a new pass draws new windows
    other_seed = datamodule(6)
    assert any(
        not np.array_equal(train[(long_one, e)]["features"], other_seed.train_set[(long_one, e)]["features"])
        for e in range(6)
    )

    loader = dm.train_dataloader()
    stream = iter(loader)
    for _ in range(3):
        next(stream)
        loader.sampler.advance(4)
    expected = next(stream)
    resumed = datamodule(5)
    resumed.load_state_dict(dm.state_dict())
    got = next(iter(resumed.train_dataloader()))
    assert got["ids"] == expected["ids"] and torch.equal(got["features"], expected["features"])


def test_validation_sees_whole_motions_once(shards):
    shard_set = ShardSet(shards)
    dm = tokenizer_datamodule(
        DataConfig(shards=str(shards), window=16, batch_size=3, num_workers=0, max_frames=196), shard_set
    )
    batches = list(dm.val_dataloader())
    frames = {i: n for b in batches for i, n in zip(b["ids"], b["lengths"].tolist(), strict=True)}
    manifest = shard_set.manifest["splits"]["val"]
    assert len(frames) == sum(b["features"].shape[0] for b in batches) == manifest["samples"]
    assert max(frames.values()) > 16  # whole motions, not training windows


def test_reconstruction_metrics_ignore_padding_and_count_codes():
    """Frames past each clip's length (padding) must not change any number."""
    gen = torch.Generator().manual_seed(0)
    normalizer = Normalizer(np.zeros(263), np.full(263, 0.05))
    target = 0.2 * torch.randn(2, 12, 263, generator=gen)
    recon = target + 0.1 * torch.randn(2, 12, 263, generator=gen)
    lengths = torch.tensor([12, 8])
    indices = torch.tensor([[0, 0, 1], [1, 5, -1]])
    clean = ReconstructionMetrics(normalizer, "humanml3d", 8)
    clean.update(recon, target, lengths, indices)
    padded_recon, padded_target = recon.clone(), target.clone()
    padded_recon[1, 8:] += 50.0
    padded_target[1, 8:] -= 50.0
    noisy = ReconstructionMetrics(normalizer, "humanml3d", 8)
    noisy.update(padded_recon, padded_target, lengths, indices)
    a, b = clean.compute(), noisy.compute()
    assert all(torch.allclose(a[k], b[k]) for k in a) and float(a["mpjpe"]) > 0.0
    assert float(a["used_codes"]) == 3.0  # codes 0, 1, 5; -1 is padding

    usage = CodeUsage(4)
    usage.update(torch.tensor([[0, 0, 1, 1, -1]]))
    perplexity, used, counts = usage.compute()
    assert float(perplexity) == pytest.approx(2.0) and float(used) == 2.0 and counts.tolist() == [2, 2, 0, 0]


def test_resume_continues_exactly_with_the_codebook_state(shards, tmp_path):
    """Weights, EMA codebook, optimizer, schedule and data position all come back on resume."""
    common = [
        *SMALL_VQ,
        "data.batch_size=4",
        "trainer.max_steps=8",
        "trainer.val_every_steps=8",
        "trainer.log_every_steps=4",
        "optim.warmup_steps=2",
    ]
    straight = tmp_path / "straight"
    run(compose_vqvae(shards, [*common, "trainer.checkpoint_every_steps=4"]), straight)
    middle = straight / "checkpoints" / "step-00000004"
    resumed = tmp_path / "resumed"
    run(compose_vqvae(shards, [*common, f"resume={middle}"]), resumed)
    a = load_tokenizer(straight).model.state_dict()
    b = load_tokenizer(resumed).model.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(load_tokenizer(middle).model.quantizer.ema_embed_sum, a["quantizer.ema_embed_sum"])
    assert [step for step, _ in val_curve(resumed)] == [7]  # no step-1 pass on a resumed run
