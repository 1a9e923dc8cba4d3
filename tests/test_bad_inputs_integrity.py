"""The smaller bad inputs: each ends in one line and exit status 2, or in a counted quarantine reason,
never in a traceback or a silent drop."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import torch
from shard_fakes import DIM, build, fake_record, fake_records

from data_pipelines.build_motion_shards import main as build_cli
from data_pipelines.build_token_shards import main as build_token_shards_main
from mgpt.cli import main as mgpt_main
from mgpt.data.shard_checks import MAX_ABS_FEATURE
from mgpt.eval.app import main as eval_main

CAPTION = "a person jumps#a/DET person/NOUN jump/VERB#0.0#0.0"


def _humanml3d(
    root: Path,
    ids: list[str],
    splits: dict[str, list[str]] | None = None,
    texts: dict[str, str] | None = None,
    features=None,
) -> Path:
    (root / "new_joint_vecs").mkdir(parents=True)
    (root / "texts").mkdir()
    rng = np.random.default_rng(0)
    for motion_id in ids:
        feats = features(motion_id) if features else rng.normal(size=(50, DIM)).astype(np.float32)
        np.save(root / "new_joint_vecs" / f"{motion_id}.npy", feats)
        (root / "texts" / f"{motion_id}.txt").write_text((texts or {}).get(motion_id, CAPTION) + "\n")
    for name, listed in (splits or {}).items():
        (root / f"{name}.txt").write_text("".join(f"{i}\n" for i in listed))
    return root


def _build(source: Path, out: Path, *extra: str) -> tuple[int, dict | None]:
    code = build_cli(["--kind", "humanml3d", "--source", str(source), "--out", str(out), *extra])
    manifest = json.loads((out / "manifest.json").read_text()) if (out / "manifest.json").is_file() else None
    return code, manifest


def test_an_all_bad_source_fails_in_one_line_even_when_all_may_be_bad(tmp_path, capsys):
    src = _humanml3d(tmp_path / "src", ["000000", "000001"])
    for path in (src / "new_joint_vecs").iterdir():
        path.write_bytes(b"not an npy file")
    code, manifest = _build(src, tmp_path / "out", "--max-bad-fraction", "1")
    err = capsys.readouterr().err
    assert code == 2 and manifest is None and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "none of the 2 inputs passed the checks (unreadable=2)" in err
    assert len((tmp_path / "out" / "quarantine.jsonl").read_text().splitlines()) == 2


def test_malformed_caption_lines_next_to_good_ones_are_counted(tmp_path):
    texts = {"000000": f"{CAPTION}\nhalf a line#tokens#not-a-number#1.0\n#only/X tokens#0#0"}
    src = _humanml3d(tmp_path / "src", ["000000", "000001"], texts=texts)
    code, manifest = _build(src, tmp_path / "out")
    assert code == 0 and manifest["captions_dropped"] == {"malformed_caption_line": 2}
    assert manifest["counts"]["total"]["written"] == 2
    lines = [json.loads(line) for line in (tmp_path / "out" / "quarantine.jsonl").read_text().splitlines()]
    assert [(e["id"], e["reason"], e["scope"]) for e in lines] == [("000000", "malformed_caption_line", "caption")] * 2
    assert "line 2" in lines[0]["detail"] and "line 3" in lines[1]["detail"]


def test_an_id_listed_in_two_splits_is_a_counted_conflict(tmp_path):
    splits = {"train": ["000000", "000001", "000002"], "val": ["000003"], "test": ["000002", "000004"]}
    src = _humanml3d(tmp_path / "src", [f"{i:06d}" for i in range(5)], splits=splits)
    code, manifest = _build(src, tmp_path / "out", "--max-bad-fraction", "0.5")
    assert code == 0
    test = manifest["counts"]["splits"]["test"]
    assert test["read"] == 2 and test["written"] == 1 and test["quarantined"]["split_conflict"] == 1
    assert manifest["splits"]["train"]["samples"] == 3  # kept in the first split that lists it
    entry = json.loads((tmp_path / "out" / "quarantine.jsonl").read_text())
    assert entry["reason"] == "split_conflict" and entry["detail"] == "listed in train.txt and test.txt; kept in train"


def test_finite_but_absurd_features_are_out_of_range(tmp_path):
    absurd = fake_record(4, 20)
    absurd.features[3, 7] = 1e30
    manifest = build(tmp_path / "s", [*fake_records(3, frames_of=lambda i: 20), absurd, fake_record(5, 20)])
    assert manifest["counts"]["total"]["quarantined"]["out_of_range"] == 1
    assert MAX_ABS_FEATURE == 1e4
    std = np.load(tmp_path / "s" / "Std.npy")
    assert np.isfinite(std).all() and std.max() < 10  # the statistics are not blown up
    entry = json.loads((tmp_path / "s" / "quarantine.jsonl").read_text())
    assert entry["reason"] == "out_of_range" and "1e+30" in entry["detail"]


def test_a_bogus_device_is_one_line_with_exit_2(tmp_path, capsys):
    shards = tmp_path / "shards"
    build(shards, fake_records(4, frames_of=lambda i: 20))
    assert eval_main(["--shards", str(shards), "--evaluator", str(shards), "--device", "bogus"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "mgpt-eval: error: --device 'bogus' is not a device: use auto, cpu, cuda or cuda:N"
    args = ["--motion-shards", str(shards), "--tokenizer", str(shards), "--out", str(tmp_path / "t")]
    assert build_token_shards_main([*args, "--device", "bogus"]) == 2
    assert "is not a device" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert build_token_shards_main([*args, "--device", "cuda:0"]) == 2
        assert "no CUDA GPU is available here" in capsys.readouterr().err


def test_mgpt_verify_needs_a_shard_set_or_a_checkpoint(tmp_path, capsys):
    assert mgpt_main(["verify", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "neither a shard folder" in err and len(err.strip().splitlines()) == 1


class _RunsShell:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_crafted_official_evaluator_is_refused_in_one_line(tmp_path, capsys):
    shards = tmp_path / "shards"
    build(shards, fake_records(4, frames_of=lambda i: 20))
    glove = tmp_path / "glove"
    glove.mkdir()
    (glove / "our_vab_words.pkl").write_bytes(pickle.dumps(["sos", "eos", "unk", "walk"]))
    np.save(glove / "our_vab_data.npy", np.zeros((4, 300), np.float32))
    (glove / "eval_meta").mkdir()
    marker = tmp_path / "ran"
    torch.save(_RunsShell(marker), glove / "finest.tar")
    args = [
        "--shards",
        str(shards),
        "--official-evaluator",
        str(glove / "finest.tar"),
        "--glove",
        str(glove),
        "--eval-meta",
        str(glove / "eval_meta"),
    ]
    assert eval_main(args) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "finest.tar holds objects other than tensors" in err
    assert not marker.exists()
    torch.save([1, 2, 3], glove / "finest.tar")  # loads safely, but is no evaluator
    assert eval_main(args) == 2
    assert "holds a list, not the dict of the networks" in capsys.readouterr().err
