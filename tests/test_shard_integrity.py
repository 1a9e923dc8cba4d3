"""Shard sets are what their manifest says, on every path that reads them: a flipped byte is named
on first read (and before training starts), a missing shard when the set is opened, a wrong sample
count with or without an index; `mgpt verify` and `python -m data_pipelines.verify` check it all."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from lm_stage_fakes import tiny_token_set
from shard_fakes import build, fake_records

from data_pipelines.verify import main as verify_main
from mgpt.cli import main as mgpt_main
from mgpt.data.config import DataConfig
from mgpt.data.integrity import ShardSetError
from mgpt.data.loader import ShardSet, make_loader
from mgpt.data.motion_batch import ExampleSpec
from mgpt.data.random_access import ShardIndexDataset
from mgpt.data.schema import decode_motion_sample, encode_npy
from mgpt.data.shards import file_entry
from mgpt.data.tario import iter_samples, write_tar
from mgpt.data.token_columns import TokenColumns, columns_file
from mgpt.data.token_shards import TokenShardSet
from mgpt.stages.pair_shards import build_pairs, write_pair_shards
from mgpt.stages.token_data import TokenDataError, load_pair_split, load_token_split
from mgpt.stages.vqvae_data import tokenizer_datamodule


@pytest.fixture()
def shards(tmp_path) -> Path:
    build(tmp_path / "s", fake_records(24, frames_of=lambda i: 20), shards_per_split=2)
    return tmp_path / "s"


def _entry(root: Path, shard: int = 1) -> dict:
    return json.loads((root / "manifest.json").read_text())["splits"]["train"]["shards"][shard]


def _flip_feature_byte(root: Path, shard: int = 1) -> tuple[Path, str]:
    """Flip one byte inside the float data of the first sample of a shard: the tar stays valid."""
    entry = _entry(root, shard)
    key, members = json.loads((root / entry["index"]).read_text())[0][:2]
    offset, size = members["features.npy"]
    path = root / entry["path"]
    data = bytearray(path.read_bytes())
    data[offset + size - 3] ^= 0x7F  # the exponent byte of a little-endian float32
    path.write_bytes(bytes(data))
    return path, key


def test_a_flipped_byte_is_named_by_every_reader(shards, capsys):
    path, key = _flip_feature_byte(shards)
    with open(path, "rb") as f:  # the damage decodes silently without the check: a value changes
        damaged = next(decode_motion_sample(m) for m in iter_samples(f) if m["__key__"] == key)
    original = next(r for r in fake_records(24, frames_of=lambda i: 20) if damaged.id == r.id)
    assert not np.array_equal(damaged.features, original.features)
    ShardSet(shards)  # the size is unchanged: opening passes, reading the damaged sample does not
    view = ShardIndexDataset(ShardSet(shards), "train", ExampleSpec())
    damaged_item = view.starts[1]  # the first sample of shard 1
    assert view[damaged_item - 1]["id"] != key  # an intact sample of the same set still reads
    with pytest.raises(ShardSetError, match=r"train/shard-000001\.tar is damaged: the SHA-256 of sample"):
        view[damaged_item]
    loader = make_loader(shards, "train", batch_size=4, rank=0, world_size=1, shuffle=False)
    with pytest.raises(ShardSetError, match=r"shard-000001\.tar is damaged"):
        list(loader)
    assert mgpt_main(["verify", str(shards)]) == 2
    err = capsys.readouterr().err
    assert "train/shard-000001.tar: SHA-256 differs" in err and "Traceback" not in err
    assert verify_main([str(shards)]) == 2
    assert "shard-000001.tar" in capsys.readouterr().err


def test_training_never_sees_a_damaged_sample(shards):
    """The stage's loader opens without hashing the shards (the first batch does not wait for the
    whole set) and stops, with the shard named, at the batch that would hold the damaged sample."""
    _, key = _flip_feature_byte(shards, shard=0)
    data = DataConfig(shards=str(shards), window=8, val_split="train", batch_size=4)
    seen: list[str] = []
    with pytest.raises(ShardSetError, match=r"shard-000000\.tar is damaged: the SHA-256 of sample"):
        for batch in tokenizer_datamodule(data, ShardSet(shards)).train_dataloader():
            seen += batch["ids"]
    assert key not in seen and len(seen) % 4 == 0


def test_an_index_without_sample_digests_falls_back_to_the_whole_shard(shards):
    """Shard sets written before indexes held per-sample digests: the first read of a shard hashes it whole."""
    manifest = json.loads((shards / "manifest.json").read_text())
    for entry in manifest["splits"]["train"]["shards"]:
        rows = [row[:2] for row in json.loads((shards / entry["index"]).read_text())]
        fresh = json.dumps(rows).encode()
        (shards / entry["index"]).write_bytes(fresh)
        entry.update(index_sha256=hashlib.sha256(fresh).hexdigest(), index_bytes=len(fresh))
    (shards / "manifest.json").write_text(json.dumps(manifest))
    _flip_feature_byte(shards, shard=1)
    view = ShardIndexDataset(ShardSet(shards), "train", ExampleSpec())
    assert view[0]["features"].shape == (20, 263)  # shard 0 is intact
    with pytest.raises(ShardSetError, match=r"train/shard-000001\.tar is damaged: its SHA-256"):
        view[view.starts[1] + 3]  # any sample of the damaged shard: the whole shard is checked


def test_a_missing_shard_is_named_when_the_set_opens(shards, capsys):
    (shards / _entry(shards, 0)["path"]).unlink()
    (shards / _entry(shards, 1)["index"]).unlink()
    with pytest.raises(
        ShardSetError,
        match=r"2 file\(s\) the manifest lists are missing: train/shard-000000\.tar, "
        r"train/shard-000001\.index\.json",
    ):
        ShardSet(shards)
    assert mgpt_main(["verify", str(shards)]) == 2
    err = capsys.readouterr().err
    assert "shard-000000.tar" in err and len(err.strip().splitlines()) == 1


def test_a_good_set_verifies(shards, capsys):
    assert mgpt_main(["verify", str(shards)]) == 0
    out = capsys.readouterr().out
    assert "motion_shards, 2 shards, 24 samples" in out and out.strip().endswith(": ok")


def _drop_samples(root: Path, shard: int, keep: int, with_index: bool) -> Path:
    """Rewrite a shard with only its first `keep` samples and make the manifest's hash and size
    match it (a consistent but wrong sample count), with or without an index entry."""
    manifest = json.loads((root / "manifest.json").read_text())
    entry = manifest["splits"]["train"]["shards"][shard]
    path = root / entry["path"]
    with open(path, "rb") as f:
        samples = [{k: bytes(v) if k != "__key__" else v for k, v in s.items()} for s in iter_samples(f)][:keep]
    write_tar(path, iter(samples))
    fresh = file_entry(root, entry["path"])
    entry.update(sha256=fresh["sha256"], bytes=fresh["bytes"])
    if with_index:
        entry.update(index_sha256=fresh["index_sha256"], index_bytes=fresh["index_bytes"])
    else:
        for name in ("index", "index_sha256", "index_bytes"):
            entry.pop(name)
    (root / "manifest.json").write_text(json.dumps(manifest))
    return path


@pytest.mark.parametrize("with_index", [False, True])
def test_the_sample_count_is_checked_with_and_without_an_index(shards, with_index):
    _drop_samples(shards, 1, keep=9, with_index=with_index)
    message = r"shard-000001\.(tar holds|index\.json lists) 9 samples, the manifest says 12"
    loader = make_loader(shards, "train", batch_size=4, rank=0, world_size=1, shuffle=False)
    with pytest.raises(ShardSetError, match=message):
        list(loader)
    with pytest.raises(ShardSetError, match=message):
        ShardIndexDataset(ShardSet(shards), "train", ExampleSpec())


@pytest.mark.parametrize(
    "text, message",
    [
        ('{"kind": "motion_shards", "spl', "not valid JSON"),
        ("[1, 2]", "does not hold a JSON object"),
        ('{"kind": "motion_shards", "schema_version": 1}', "no 'splits' object"),
    ],
)
def test_an_unusable_manifest_is_one_clear_line(shards, text, message, capsys):
    (shards / "manifest.json").write_text(text)
    with pytest.raises(ShardSetError, match=message):
        ShardSet(shards)
    assert mgpt_main(["verify", str(shards)]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "field, value", [("path", "../outside.tar"), ("path", "/etc/x.tar"), ("index", "../../x.json")]
)
def test_a_manifest_entry_pointing_outside_the_set_is_refused(shards, field, value):
    manifest = json.loads((shards / "manifest.json").read_text())
    manifest["splits"]["train"]["shards"][0][field] = value
    (shards / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ShardSetError, match="malformed shard entry in split 'train'"):
        ShardSet(shards)


def test_damaged_statistics_are_refused(shards):
    std = np.load(shards / "Std.npy")
    np.save(shards / "Std.npy", std * 2)
    with pytest.raises(ShardSetError, match=r"Std\.npy is damaged"):
        ShardSet(shards).normalizer()


def test_token_and_pair_shards_are_checked_on_read(tmp_path, capsys):
    """(Each set is damaged before this process first reads it: a file verified once is trusted.)
    The LM stages read a token set's columns file, not its shards; a damaged token shard is named
    by `mgpt verify`, a missing one when the set opens."""
    items = load_token_split(tiny_token_set(tmp_path / "source"), "train")
    tokens = tiny_token_set(tmp_path / "tok")
    pairs_root = tmp_path / "pairs"
    write_pair_shards(
        {"train": build_pairs(items, 32, seed=0, draws_per_motion=2)}, pairs_root, seed=0, shards_per_split=2
    )
    for path in (
        tokens / columns_file("train"),
        tokens / _entry(tokens, 1)["path"],
        pairs_root / _entry(pairs_root, 1)["path"],
    ):
        data = bytearray(path.read_bytes())
        data[700] ^= 0x01
        path.write_bytes(bytes(data))
    with pytest.raises(TokenDataError, match=r"token_columns-train\.tar is damaged"):
        load_token_split(tokens, "train")
    with pytest.raises(TokenDataError, match=r"shard-000001\.tar is damaged"):
        load_pair_split(pairs_root, "train")
    assert mgpt_main(["verify", str(tokens)]) == 2
    err = capsys.readouterr().err
    assert "train/shard-000001.tar: SHA-256 differs" in err and "token_columns-train.tar: missing or its SHA-256" in err
    for root, load in ((tokens, load_token_split), (pairs_root, load_pair_split)):
        (root / _entry(root, 1)["path"]).unlink()
        with pytest.raises(TokenDataError, match=r"missing: train/shard-000001\.tar"):
            load(root, "train")


def test_verify_names_token_columns_that_do_not_hold_what_the_shards_hold(tmp_path, capsys):
    tokens = tiny_token_set(tmp_path / "tok")
    assert mgpt_main(["verify", str(tokens)]) == 0
    samples = TokenShardSet(tokens).read_split("train")
    samples[3].captions[0].text = "someone else entirely"
    path = tokens / columns_file("train")
    TokenColumns.from_samples(samples).write(path)  # a columns file of other data, recorded as good
    manifest = json.loads((tokens / "manifest.json").read_text())
    manifest["extras"][path.name] = {
        "bytes": path.stat().st_size,
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
    }
    (tokens / "manifest.json").write_text(json.dumps(manifest))
    capsys.readouterr()
    assert mgpt_main(["verify", str(tokens)]) == 2
    err = capsys.readouterr().err
    assert "token_columns-train.tar: does not hold what the split's shards hold (differs in ['captions.jsonl'" in err


def test_streaming_a_remote_shard_verifies_it_at_its_end(shards):
    """Non-local URLs (pipe:, http) are hashed as they stream, and their count checked at the end."""
    from mgpt.data.tario import iter_shard

    entry = _entry(shards, 1)
    url = f"pipe:cat {shards / entry['path']}"
    assert len(list(iter_shard(url, sha256=entry["sha256"], samples=12))) == 12
    with pytest.raises(ShardSetError, match="holds 12 samples, the manifest says 13"):
        list(iter_shard(url, sha256=entry["sha256"], samples=13))
    with pytest.raises(ShardSetError, match="damaged"):
        list(iter_shard(url, sha256="0" * 64, samples=12))


def test_the_encoded_features_keep_their_layout():
    """The flip helper above relies on the features member ending with the last float's bytes."""
    features = np.arange(6, dtype=np.float32).reshape(2, 3)
    assert encode_npy(features).endswith(features.tobytes())
