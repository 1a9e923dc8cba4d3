"""Token shards: every motion of every split (mirrors included) tokenised by a trained tokenizer,
byte-identical on a second run, read back through the token-shard reader."""

from __future__ import annotations

import hashlib
import json
import shutil
import socket

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from vq_testing import SMALL_VQ, compose_vqvae, procedural_shards

from data_pipelines.build_token_shards import build_token_shards, shift_offsets, shifted_copy
from data_pipelines.build_token_shards import main as build_token_shards_main
from mgpt.data.loader import ShardSet
from mgpt.data.records import Caption
from mgpt.data.schema import MotionMeta, MotionSample, decode_motion_sample
from mgpt.data.tario import iter_samples, open_shard
from mgpt.data.token_columns import columns_file
from mgpt.data.token_shards import TokenShardError, TokenShardSet
from mgpt.hashing import folder_sha256
from mgpt.stages.token_data import load_token_split
from mgpt.train.run import run
from mgpt.vq.checkpoint import TokenizerLoadError, load_tokenizer, resolve_checkpoint


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("tokens")
    shards = procedural_shards(root, num_motions=24, mirror=True)
    cfg = compose_vqvae(
        shards,
        [
            *SMALL_VQ,
            "data.batch_size=8",
            "trainer.max_steps=4",
            "trainer.val_every_steps=4",
            "trainer.log_every_steps=2",
            "optim.warmup_steps=1",
        ],
    )
    run(cfg, root / "run")
    return shards, root / "run"


def _motions(shards) -> dict[str, object]:
    source = ShardSet(shards)
    out = {}
    for split in source.splits:
        for entry in source.shards(split):
            with open_shard(entry.url) as stream:
                out.update({s.id: s for s in (decode_motion_sample(m) for m in iter_samples(stream))})
    return out


def _build(shards, run_dir, out, *extra) -> int:
    return build_token_shards_main(
        ["--motion-shards", str(shards), "--tokenizer", str(run_dir), "--out", str(out), "--batch-size", "5", *extra]
    )


def test_every_motion_is_tokenised_and_reads_back(trained, tmp_path):
    shards, run_dir = trained
    assert _build(shards, run_dir, tmp_path / "tok") == 0
    tokens = TokenShardSet(tmp_path / "tok")
    motions = _motions(shards)
    tokenizer = load_tokenizer(run_dir)
    assert tokens.splits == ShardSet(shards).splits and tokens.codebook_size == 64
    seen = {}
    for split in tokens.splits:
        for sample in tokens.read_split(split):
            seen[sample.id] = sample
            motion = motions[sample.id]
            assert sample.meta.split == split == motion.meta.split
            assert sample.codes.dtype == np.int16 and len(sample.codes) == motion.meta.num_frames // 4
            assert sample.meta.num_frames == motion.meta.num_frames and sample.meta.downsample == 4
            assert sample.meta.mirror_of == motion.meta.mirror_of
            assert [c.to_dict() for c in sample.captions] == [c.to_dict() for c in motion.captions]
    assert set(seen) == set(motions)
    assert any(s.meta.mirror_of for s in seen.values())  # mirrored copies are tokenised too
    # The codes are the tokenizer's, one motion at a time (batching must not change them).
    for sample_id in list(seen)[:6]:
        feats = torch.from_numpy(np.asarray(tokenizer.normalizer.normalize(motions[sample_id].features), np.float32))
        codes, _ = tokenizer.model.encode(feats[None])
        assert np.array_equal(codes[0].numpy(), seen[sample_id].codes.astype(np.int64))
    all_codes = np.concatenate([s.codes for s in seen.values()])
    assert len(np.unique(all_codes)) > 1 and all_codes.max() < 64
    manifest = tokens.manifest
    checkpoint = resolve_checkpoint(run_dir)
    assert manifest["tokenizer"]["sha256"] == folder_sha256(checkpoint)
    assert manifest["tokenizer"]["checkpoint"] == str(checkpoint.resolve())
    assert manifest["source"]["path"] == str(shards.resolve())
    assert manifest["source"]["manifest_sha256"] == hashlib.sha256((shards / "manifest.json").read_bytes()).hexdigest()
    # The LM stages read each split's columns file, which holds what they use of every sample.
    for split in tokens.splits:
        assert columns_file(split) in manifest["extras"]
        items, samples = load_token_split(tmp_path / "tok", split), tokens.read_split(split)
        assert len(items) == len(samples)
        for item, sample in zip(items, samples):
            assert item.id == sample.id and np.array_equal(item.codes, sample.codes.astype(np.int64))
            assert (item.num_frames, item.fps, item.downsample) == (
                sample.meta.num_frames,
                sample.meta.fps,
                sample.meta.downsample,
            )
            assert [(c.text, c.start, c.end) for c in item.captions] == [
                (c.text, c.start, c.end) for c in sample.captions
            ]


def test_shifted_copies_encode_train_motions_from_later_first_frames(trained, tmp_path, capsys):
    shards, run_dir = trained
    assert _build(shards, run_dir, tmp_path / "tok", "--shifted-copies", "3") == 0
    assert "shifted copies" in capsys.readouterr().out
    tokens, motions, tokenizer = TokenShardSet(tmp_path / "tok"), _motions(shards), load_tokenizer(run_dir)
    manifest = tokens.manifest
    assert manifest["shift_frames"] == [1, 2, 3]
    source = ShardSet(shards).manifest["splits"]
    for split in tokens.splits:
        samples, info = tokens.read_split(split), manifest["splits"][split]
        copies = [s for s in samples if s.meta.shift_of is not None]
        assert len(samples) == info["samples"] == source[split]["samples"] + len(copies)
        if split != "train":  # held-out motions are counted once
            assert copies == [] and "shifted" not in info
            continue
        assert info["shifted"] == len(copies) > 0
        assert info["shifted"] + info["not_shifted"] == 3 * source[split]["samples"]
        assert {s.meta.shift_frames for s in copies} == {1, 2, 3}
        for copy in copies[:: max(1, len(copies) // 8)]:
            parent, k = motions[copy.meta.shift_of], copy.meta.shift_frames
            assert copy.id == f"{parent.id}~{k}" and copy.meta.num_frames == parent.meta.num_frames - k
            feats = torch.from_numpy(np.asarray(tokenizer.normalizer.normalize(parent.features[k:]), np.float32))
            codes, _ = tokenizer.model.encode(feats[None])
            assert np.array_equal(codes[0].numpy(), copy.codes.astype(np.int64))
            seconds = k / parent.meta.fps
            for mine, theirs in zip(copy.captions, parent.captions, strict=True):
                assert mine.text == theirs.text
                if not theirs.whole:
                    assert mine.end == pytest.approx(theirs.end - seconds)
        # The columns the LM stages read hold the copies too.
        assert len(load_token_split(tmp_path / "tok", split)) == len(samples)
    assert _build(shards, run_dir, tmp_path / "tok4", "--shifted-copies", "4") == 2
    assert "--shifted-copies must be between 0 and 3" in capsys.readouterr().err


def test_shift_offsets_and_the_copies_left_out():
    assert [shift_offsets(n, 4) for n in range(4)] == [[], [2], [1, 3], [1, 2, 3]]
    assert shift_offsets(7, 8) == [1, 2, 3, 4, 5, 6, 7]
    meta = MotionMeta(id="m", source="s", fps=20.0, skeleton="humanml3d", num_frames=10, split="train")
    spans = [Caption("whole"), Caption("early", start=0.0, end=0.1), Caption("late", start=0.05, end=0.5)]
    sample = MotionSample(meta=meta, features=np.zeros((10, 263), np.float32), captions=spans[::2])
    copy = shifted_copy(sample, 2, 4)
    assert copy is not None and copy.features.shape[0] == copy.meta.num_frames == 8
    assert [(c.text, c.start, c.end) for c in copy.captions] == [("whole", 0.0, 0.0), ("late", 0.0, 0.4)]
    assert shifted_copy(sample, 7, 4) is None  # 3 frames left: less than one code
    sample.captions = spans
    assert shifted_copy(sample, 2, 4) is None  # "early" would end inside the dropped frames


def test_a_second_run_is_byte_identical(trained, tmp_path):
    shards, run_dir = trained
    out = tmp_path / "tok"
    assert _build(shards, run_dir, out) == 0
    first = {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    assert _build(shards, run_dir, out) == 2  # refuses to overwrite by default
    shutil.rmtree(out)
    assert _build(shards, run_dir, out) == 0
    second = {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    assert first.keys() == second.keys()
    assert [str(k) for k in first if first[k] != second[k]] == []
    assert any(k.suffix == ".tar" for k in first)


def test_bad_inputs_exit_with_a_reason(trained, tmp_path, capsys):
    shards, run_dir = trained
    assert _build(shards, tmp_path / "no_run", tmp_path / "tok") == 2
    assert "neither a complete checkpoint" in capsys.readouterr().err
    bad = tmp_path / "wrong_dim"
    shutil.copytree(shards, bad)
    manifest = json.loads((bad / "manifest.json").read_text())
    manifest["feature_dim"] = 251
    (bad / "manifest.json").write_text(json.dumps(manifest))
    assert _build(bad, run_dir, tmp_path / "tok2") == 2
    assert "251-d" in capsys.readouterr().err
    with pytest.raises(TokenShardError, match="missing"):
        TokenShardSet(tmp_path / "nothing")
    with pytest.raises(TokenizerLoadError):
        load_tokenizer(shards)


def _rank_worker(rank: int, world: int, port: int, shards: str, run_dir: str, out: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        build_token_shards(shards, run_dir, out, batch_size=5)
    finally:
        dist.destroy_process_group()


def test_two_ranks_write_the_same_shards_as_one_process(trained, tmp_path):
    shards, run_dir = trained
    build_token_shards(shards, run_dir, tmp_path / "one", batch_size=5)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # fork: the ranks inherit the imported modules instead of importing torch again.
    mp.start_processes(
        _rank_worker,
        args=(2, port, str(shards), str(run_dir), str(tmp_path / "two")),
        nprocs=2,
        join=True,
        start_method="fork",
    )
    one, two = tmp_path / "one", tmp_path / "two"
    files = sorted(p.relative_to(one) for p in one.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(two) for p in two.rglob("*") if p.is_file())
    assert [str(f) for f in files if (one / f).read_bytes() != (two / f).read_bytes()] == []
    assert len(json.loads((two / "manifest.json").read_text())["splits"]["train"]["shards"]) == 2  # one per rank


def test_builds_are_locked_and_damaged_source_shards_refused(trained, tmp_path, capsys):
    from mgpt.data.build_output import BuildLock

    shards, run_dir = trained
    out = tmp_path / "tok"
    with BuildLock(out, RuntimeError):
        assert _build(shards, run_dir, out) == 2
        assert "another build is writing" in capsys.readouterr().err
    damaged = shutil.copytree(shards, tmp_path / "damaged")
    entry = json.loads((damaged / "manifest.json").read_text())["splits"]["train"]["shards"][0]
    data = bytearray((damaged / entry["path"]).read_bytes())
    data[-2000] ^= 0x10
    (damaged / entry["path"]).write_bytes(bytes(data))
    assert _build(damaged, run_dir, out) == 2
    assert f"{entry['path']} is damaged" in capsys.readouterr().err
    assert not out.exists()
