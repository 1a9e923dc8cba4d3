"""Motion shard writer: round trip, determinism, manifest counts, quarantine, bad-fraction failure."""

from __future__ import annotations

import hashlib
import io
import json
import tarfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from shard_fakes import DIM, build, fake_record, fake_records

from data_pipelines.build_motion_shards import build_parser, resolve_options
from data_pipelines.build_motion_shards import main as build_cli
from mgpt.data.records import REJECT_REASONS, Caption, MotionRecord, Rejected
from mgpt.data.schema import (
    SchemaError,
    TokenMeta,
    TokenSample,
    decode_motion_sample,
    decode_npy,
    decode_token_sample,
    encode_npy,
    encode_token_sample,
    shard_key,
)
from mgpt.data.shards import ShardBuildError, ShardRule, TooManyBadInputs
from mgpt.data.tario import ShardFormatError, iter_samples, write_tar
from mgpt.motion.mirror import mirror_features


def read_split(out: Path, split: str) -> dict:
    manifest = json.loads((out / "manifest.json").read_text())
    samples = {}
    for shard in manifest["splits"][split]["shards"]:
        with open(out / shard["path"], "rb") as f:
            for raw in iter_samples(f):
                s = decode_motion_sample(raw)
                samples[s.id] = s
    return samples


def test_npy_codec_matches_numpy_and_refuses_pickle():
    arr = np.arange(24, dtype=np.float32).reshape(4, 6)
    buf = io.BytesIO()
    np.save(buf, arr)
    assert np.array_equal(decode_npy(buf.getvalue()), arr)
    assert np.array_equal(decode_npy(encode_npy(arr)), arr)
    assert np.array_equal(decode_npy(encode_npy(np.asfortranarray(arr))), arr)
    obj = io.BytesIO()
    np.save(obj, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(SchemaError, match="object arrays"):
        decode_npy(obj.getvalue())
    with pytest.raises(SchemaError):
        decode_npy(encode_npy(arr)[:-4])  # truncated data


def test_token_sample_round_trip():
    meta = TokenMeta(id="000001", source="fake", fps=20.0, skeleton="humanml3d", num_frames=40, split="train")
    sample = TokenSample(
        meta=meta,
        codes=np.array([3, 511, 0, 7, 9, 2, 1, 4, 8, 6], dtype=np.int64),
        captions=[Caption("a person waves")],
    )
    back = decode_token_sample(encode_token_sample(sample))
    assert back.codes.dtype == np.int16 and back.codes.tolist() == sample.codes.tolist()
    assert back.meta == meta and back.captions[0].text == "a person waves"


def test_round_trip_returns_the_same_arrays_and_captions(tmp_path):
    records = fake_records(30, split_of=lambda i: "val" if i % 5 == 0 else "train")
    manifest = build(tmp_path / "s", records, shards_per_split=4)
    back = {**read_split(tmp_path / "s", "train"), **read_split(tmp_path / "s", "val")}
    assert sorted(back) == sorted(r.id for r in records)
    for rec in records:
        got = back[rec.id]
        assert got.features.dtype == np.float32 and np.array_equal(got.features, rec.features)
        assert [c.to_dict() for c in got.captions] == [c.to_dict() for c in rec.captions]
        assert got.meta.split == rec.split and got.meta.num_frames == rec.num_frames and got.meta.fps == 20.0
        assert got.meta.mirror_of is None
    assert manifest["feature_dim"] == DIM and manifest["skeleton"] == "humanml3d" and manifest["fps"] == 20.0


def test_webdataset_reads_the_shards(tmp_path):
    import webdataset as wds

    records = fake_records(6)
    build(tmp_path / "s", records, shards_per_split=2)
    urls = sorted(str(p) for p in (tmp_path / "s" / "train").glob("*.tar"))
    samples = [decode_motion_sample(raw) for raw in wds.WebDataset(urls, shardshuffle=False, empty_check=False)]
    assert sorted(s.id for s in samples) == [r.id for r in records]


def test_reader_handles_long_names_and_refuses_truncated_shards(tmp_path):
    long_key = "k" * 150  # longer than a tar header's name field
    write_tar(tmp_path / "a.tar", iter([{"__key__": long_key, "meta.json": b"{}"}, {"__key__": "b", "x.bin": b"12"}]))
    data = (tmp_path / "a.tar").read_bytes()
    with open(tmp_path / "a.tar", "rb") as f:
        got = list(iter_samples(f))
    assert [s["__key__"] for s in got] == [long_key, "b"] and bytes(got[1]["x.bin"]) == b"12"
    with tarfile.open(tmp_path / "a.tar") as tar:  # and the stdlib agrees on the names
        assert tar.getnames() == [f"{long_key}.meta.json", "b.x.bin"]
    with pytest.raises(ShardFormatError, match="truncated"):
        list(iter_samples(io.BytesIO(data[:1500])))


def test_two_samples_with_one_tar_key_are_refused(tmp_path):
    # shard_key("a~1") == "a_1": read back, the two would be one sample with both members.
    samples = [{"__key__": shard_key(i), "meta.json": b"{}"} for i in ("a_1", "b", "a~1")]
    with pytest.raises(ShardFormatError, match="two samples have the tar key 'a_1'"):
        write_tar(tmp_path / "a.tar", iter(samples))


def test_same_input_and_seed_give_byte_identical_tars(tmp_path):
    records = fake_records(40, split_of=lambda i: "test" if i % 4 == 0 else "train")
    build(tmp_path / "a", records, shards_per_split=4, seed=7)
    build(tmp_path / "b", list(reversed(records)), shards_per_split=4, seed=7)  # input order must not matter
    build(tmp_path / "c", records, shards_per_split=4, seed=8)
    tars_a = sorted((tmp_path / "a").rglob("*.tar"))
    assert len(tars_a) == 8
    for path in tars_a:
        rel = path.relative_to(tmp_path / "a")
        assert path.read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    assert any(p.read_bytes() != (tmp_path / "c" / p.relative_to(tmp_path / "a")).read_bytes() for p in tars_a)
    # Runs a second apart must match too: no header field may depend on time or on who ran it.
    with tarfile.open(tars_a[0]) as tar:
        headers = {(m.mtime, m.uid, m.gid, m.uname, m.gname, m.mode) for m in tar.getmembers()}
    assert headers == {(0, 0, 0, "", "", 0o444)}


def test_manifest_counts_add_up_and_shards_are_even(tmp_path):
    records: list = fake_records(45, split_of=lambda i: "val" if i % 9 == 0 else "train")
    records += [Rejected(id=f"gone{i}", reason="missing_motion", source="fake") for i in range(3)]
    records.append(fake_record(99, frames=3, split="val"))  # too short
    manifest = build(tmp_path / "s", records, shards_per_split=4, mirror=True)
    for split, c in manifest["counts"]["splits"].items():
        assert c["read"] == c["written"] + sum(c["quarantined"].values())
        entry = manifest["splits"].get(split)
        if entry:
            sizes = [s["samples"] for s in entry["shards"]]
            assert sum(sizes) == entry["samples"] == c["written"] + c["mirrors_added"]
            assert max(sizes) - min(sizes) <= 1
    total = manifest["counts"]["total"]
    assert total["read"] == len(records) and total["quarantined"]["missing_motion"] == 3
    assert total["quarantined"]["too_short"] == 1 and total["mirrors_added"] == 45
    for entry in manifest["splits"].values():
        for shard in entry["shards"]:
            path = tmp_path / "s" / shard["path"]
            assert hashlib.sha256(path.read_bytes()).hexdigest() == shard["sha256"]
    assert manifest["schema_version"] == 1 and manifest["stats"]["split"] == "train"


def test_the_cli_frame_limits_are_the_skeletons_unless_given():
    for kind, lengths in (("humanml3d", (40, 199)), ("kit", (24, 199))):
        options = resolve_options(build_parser().parse_args(["--out", "o", "--kind", kind]))
        assert (options.min_frames, options.max_frames) == lengths, kind
    options = resolve_options(build_parser().parse_args(["--out", "o", "--kind", "kit", "--min-frames", "30"]))
    assert (options.min_frames, options.max_frames) == (30, 199)


def test_shard_rule_gives_whole_shards_per_slot():
    rule = ShardRule(world_size=64, workers_per_rank=4, min_samples_per_shard=16, max_samples_per_shard=2000)
    assert rule.num_shards(23384 * 2) == 256  # HumanML3D train with mirrors
    assert rule.num_shards(1_000_000) % 256 == 0 and 1_000_000 / rule.num_shards(1_000_000) <= 2000
    for n in (1, 15, 16, 100, 1460, 4000):
        k = rule.num_shards(n)
        assert k & (k - 1) == 0 and k * 16 <= max(n, 16) and k <= 256


def test_mirror_adds_missing_copies_only(tmp_path):
    base = fake_record(1, 20)
    existing_twin = MotionRecord(
        id="M000002",
        source="fake",
        fps=20.0,
        features=np.zeros((20, DIM), np.float32),
        captions=[Caption("given twin")],
        split="train",
    )
    records = [base, fake_record(2, 20), existing_twin]
    manifest = build(tmp_path / "s", records, mirror=True)
    back = read_split(tmp_path / "s", "train")
    assert sorted(back) == ["000001", "000002", "M000001", "M000002"]
    assert manifest["counts"]["total"]["mirrors_added"] == 1
    twin = back["M000001"]
    assert twin.meta.mirror_of == "000001" and back["M000002"].meta.mirror_of == "000002"
    assert np.allclose(twin.features, mirror_features(base.features, skeleton="humanml3d"))
    assert twin.captions[0].text.startswith("a person walks to the right")
    assert "right/ADJ" in twin.captions[0].tokens
    assert back["M000002"].captions[0].text == "given twin"  # the source's own twin is kept as given


def test_quarantine_covers_every_reason(tmp_path):
    reader_reasons = [r for r in REJECT_REASONS]
    items: list = [Rejected(id=f"r_{r}", reason=r, source="fake", detail="from reader") for r in reader_reasons]
    good = fake_records(4)
    nan = fake_record(10, 20)
    nan.features[3, 5] = np.nan
    items += good + [
        nan,
        fake_record(11, 4),  # too_short
        fake_record(12, 80),  # too_long
        MotionRecord(id="wrongdim", source="fake", fps=20.0, features=np.zeros((20, 12), np.float32)),
        MotionRecord(id="rank3", source="fake", fps=20.0, features=np.zeros((20, DIM, 1), np.float32)),
        MotionRecord(id="kitrec", source="fake", fps=12.5, skeleton="kit", features=np.zeros((20, 251), np.float32)),
        fake_record(13, 20, captions=[Caption("   "), Caption("")]),  # empty_caption
        fake_record(14, 20, captions=[]),  # missing_text (captions required)
        fake_record(0, 20),  # duplicate_id of good[0]
    ]
    manifest = build(tmp_path / "s", items, require_captions=True)
    lines = [json.loads(line) for line in (tmp_path / "s" / "quarantine.jsonl").read_text().splitlines()]
    assert all(set(e) >= {"id", "reason", "source", "detail"} for e in lines)
    by_reason = Counter(e["reason"] for e in lines)
    expected = Counter(reader_reasons)
    expected.update(
        [
            "non_finite",
            "too_short",
            "too_long",
            "bad_shape",
            "bad_shape",
            "bad_shape",
            "empty_caption",
            "missing_text",
            "duplicate_id",
        ]
    )
    assert by_reason == expected
    assert manifest["counts"]["total"]["quarantined"] == {r: expected[r] for r in REJECT_REASONS}
    assert {e["id"] for e in lines if e["reason"] == "bad_shape"} == {"r_bad_shape", "wrongdim", "rank3", "kitrec"}
    assert sorted(read_split(tmp_path / "s", "train")) == [r.id for r in good]


def test_unusable_subclip_captions_are_dropped_and_counted(tmp_path):
    caps = [Caption("whole"), Caption("too short span", start=0.0, end=0.2), Caption("ok span", start=0.0, end=1.0)]
    manifest = build(tmp_path / "s", [fake_record(1, 30, captions=caps)])
    got = read_split(tmp_path / "s", "train")["000001"]
    assert [c.text for c in got.captions] == ["whole", "ok span"]
    assert manifest["captions_dropped"] == {"subclip_too_short": 1}


def test_too_many_bad_inputs_fail_with_a_clear_message(tmp_path):
    items = fake_records(10) + [Rejected(id=f"bad{i}", reason="unreadable", source="fake") for i in range(2)]
    with pytest.raises(TooManyBadInputs, match=r"2 of 12 inputs .* max_bad_fraction=5\.0%"):
        build(tmp_path / "s", items, max_bad_fraction=0.05)
    assert not (tmp_path / "s" / "manifest.json").exists()
    assert len((tmp_path / "s" / "quarantine.jsonl").read_text().splitlines()) == 2
    build(tmp_path / "t", fake_records(2))
    with pytest.raises(ShardBuildError, match="already holds"):
        build(tmp_path / "t", fake_records(2))


def _humanml3d_folder(root: Path, good: int, corrupt: int) -> None:
    (root / "new_joint_vecs").mkdir(parents=True)
    (root / "texts").mkdir()
    rng = np.random.default_rng(0)
    for i in range(good + corrupt):
        mid = f"{i:06d}"
        path = root / "new_joint_vecs" / f"{mid}.npy"
        if i < good:
            np.save(path, rng.normal(size=(50, DIM)).astype(np.float32))
        else:
            path.write_bytes(b"not an npy file")
        (root / "texts" / f"{mid}.txt").write_text(f"a person jumps {i}#a/DET person/NOUN jump/VERB#0.0#0.0\n")


def test_cli_exits_2_without_traceback_when_too_much_is_bad(tmp_path, capsys):
    _humanml3d_folder(tmp_path / "src", good=6, corrupt=2)
    args = ["--kind", "humanml3d", "--source", str(tmp_path / "src"), "--out", str(tmp_path / "out")]
    assert build_cli(args) == 2
    err = capsys.readouterr().err
    assert "max_bad_fraction" in err and "unreadable=2" in err and "Traceback" not in err
    assert build_cli(args + ["--max-bad-fraction", "0.3", "--shards-per-split", "2"]) == 0
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["counts"]["total"]["written"] == 6 and manifest["source"]["kind"] == "humanml3d"
    assert manifest["command"][1:] == args + ["--max-bad-fraction", "0.3", "--shards-per-split", "2"]
    assert build_cli(args + ["--option", "no_such_option=1", "--overwrite"]) == 2
    assert "no_such_option" in capsys.readouterr().err


def test_joints_only_records_are_written_as_features(tmp_path):
    from motion_synthetic import synthetic_clip

    from mgpt.motion import get_skeleton, joints_to_features

    joints = synthetic_clip(get_skeleton("humanml3d"), frames=30).astype(np.float32)
    rec = MotionRecord(id="j1", source="fake", fps=20.0, joints=joints, captions=[Caption("walks")], split="train")
    bad = MotionRecord(id="j2", source="fake", fps=20.0, joints=np.zeros((30, 5, 2), np.float32), split="train")
    manifest = build(tmp_path / "s", [rec, bad])
    got = read_split(tmp_path / "s", "train")["j1"]
    assert got.features.shape == (29, DIM)
    assert np.allclose(got.features, joints_to_features(joints, skeleton="humanml3d"), atol=1e-6)
    assert manifest["counts"]["total"]["quarantined"]["bad_shape"] == 1


def test_real_humanml3d_clips_round_trip_with_mirrors(shared_data, tmp_path):
    src = shared_data / "humanml3d_mini"
    assert build_cli(["--kind", "humanml3d", "--source", str(src), "--out", str(tmp_path / "s"), "--mirror"]) == 0
    back = read_split(tmp_path / "s", "train")
    assert sorted(back) == ["000000", "012314", "M000000", "M012314"]
    for mid in ("000000", "012314"):
        original = np.load(src / "new_joint_vecs" / f"{mid}.npy")
        assert np.array_equal(back[mid].features, original)
        assert back[f"M{mid}"].meta.mirror_of == mid
        assert np.allclose(back[f"M{mid}"].features, mirror_features(original, skeleton="humanml3d"))
    assert "right" in back["M000000"].captions[0].text and "left" in back["000000"].captions[0].text
