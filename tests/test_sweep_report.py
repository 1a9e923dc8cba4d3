"""A Hydra multirun over K gives one run folder per value, and the sweep report summarises them."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from vq_testing import QUIET, SMALL_VQ, procedural_shards

from data_pipelines.sweep_report import main as sweep_report_main

REPO = Path(__file__).resolve().parents[1]


def _train_cli() -> list[str]:
    script = Path(sys.executable).with_name("mgpt-train")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "mgpt.train.app"]


def test_multirun_over_codebook_sizes_produces_the_report(tmp_path):
    shards = procedural_shards(tmp_path, num_motions=24)
    sweep = tmp_path / "sweep"
    overrides = [
        "stage=vqvae",
        *[o for o in SMALL_VQ if "codebook_size" not in o],
        "model.vq.codebook_size=16,32",
        f"data.shards={shards}",
        "data.batch_size=4",
        "trainer.max_steps=3",
        "trainer.val_every_steps=3",
        "trainer.log_every_steps=1",
        *QUIET,
        f"hydra.sweep.dir={sweep}",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    done = subprocess.run(
        [*_train_cli(), "--multirun", *overrides], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    runs = sorted(p for p in sweep.iterdir() if p.is_dir())
    assert [p.name for p in runs] == ["0", "1"]  # one folder per K (hydra.sweep.subdir = job number)

    report = subprocess.run(
        [sys.executable, "-m", "data_pipelines.sweep_report", str(sweep)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert report.returncode == 0, report.stderr
    with open(sweep / "sweep_report.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["K"]) for r in rows] == [16, 32]
    for row, run_dir in zip(rows, runs, strict=True):
        metrics = json.loads((run_dir / "metrics.json").read_text())
        assert row["run"] == run_dir.name and row["status"] == "ok" and int(row["steps"]) == 3
        assert float(row["mpjpe_mm"]) == pytest.approx(metrics["metrics"]["val/mpjpe"])
        assert float(row["used_codes"]) == metrics["metrics"]["val/used_codes"] <= int(row["K"])
        assert float(row["wall_time_s"]) == metrics["wall_time_s"]
        assert row["swept"] == f"model.vq.codebook_size={row['K']}"
    markdown = (sweep / "sweep_report.md").read_text()
    assert "| 0 | model.vq.codebook_size=16 | 16 |" in markdown and "Lowest MPJPE" in markdown


def _fake_run(folder: Path, k: int, metrics: dict | None, quantizer: str | None = None) -> None:
    folder.mkdir(parents=True)
    kind = f"    quantizer: {quantizer}\n" if quantizer else ""
    (folder / "config.yaml").write_text(f"model:\n  vq:\n    codebook_size: {k}\n{kind}")
    (folder / "run.json").write_text("{}")
    if metrics is not None:
        (folder / "metrics.json").write_text(json.dumps({"steps": 10, "wall_time_s": 1.5, "metrics": metrics}))


def test_unfinished_runs_are_listed_and_an_empty_folder_is_an_error(tmp_path, capsys):
    _fake_run(
        tmp_path / "0",
        512,
        {"val/mpjpe": 50.0, "val/pa_mpjpe": 40.0, "val/accl": 7.0, "val/perplexity": 300.0, "val/used_codes": 480.0},
    )
    _fake_run(tmp_path / "1", 256, None)
    _fake_run(tmp_path / "2", 1024, {"val/mpjpe": 60.0})
    (tmp_path / "0" / "checkpoints" / "step-1").mkdir(parents=True)
    (tmp_path / "0" / "checkpoints" / "step-1" / "config.yaml").write_text("model: {}\n")
    assert sweep_report_main([str(tmp_path)]) == 0
    with open(tmp_path / "sweep_report.csv") as f:
        rows = {r["K"]: r for r in csv.DictReader(f)}
    assert sorted(rows, key=int) == ["256", "512", "1024"]  # checkpoint folders are not runs
    assert rows["256"]["status"] == "no metrics.json" and rows["256"]["mpjpe_mm"] == ""
    assert rows["1024"]["status"].startswith("missing val/pa_mpjpe")
    assert rows["512"]["quantizer"] == "ema"  # a run from before the quantizer kinds
    assert "K = 512, ema (50.0 mm" in (tmp_path / "sweep_report.md").read_text()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert sweep_report_main([str(empty)]) == 2
    assert "no run folders" in capsys.readouterr().err


def test_quantizer_kinds_are_a_column_and_sort_within_each_vocabulary(tmp_path):
    metrics = {"val/mpjpe": 0.0, "val/pa_mpjpe": 1.0, "val/accl": 1.0, "val/perplexity": 9.0, "val/used_codes": 9.0}
    for i, (k, kind, mpjpe) in enumerate(
        [(1024, "rvq", 70.0), (512, "fsq", 55.0), (512, "ema", 60.0), (1000, "fsq", 65.0)]
    ):
        _fake_run(tmp_path / str(i), k, {**metrics, "val/mpjpe": mpjpe}, kind)
    assert sweep_report_main([str(tmp_path)]) == 0
    with open(tmp_path / "sweep_report.csv") as f:
        rows = [(r["K"], r["quantizer"]) for r in csv.DictReader(f)]
    assert rows == [("512", "ema"), ("512", "fsq"), ("1000", "fsq"), ("1024", "rvq")]
    markdown = (tmp_path / "sweep_report.md").read_text()
    assert "| 1 |  | 512 | fsq | 55.0 |" in markdown and "K = 512, fsq (55.0 mm, run `1`)" in markdown


def test_whole_split_code_usage_and_the_eval_fid_are_read_from_each_run(tmp_path):
    metrics = {"val/mpjpe": 50.0, "val/pa_mpjpe": 1.0, "val/accl": 1.0, "val/perplexity": 9.0, "val/used_codes": 9.0}
    _fake_run(tmp_path / "0", 512, metrics, "fsq")
    _fake_run(tmp_path / "1", 512, metrics, "ema")
    (tmp_path / "0" / "code_usage.json").write_text(json.dumps({"split": "train", "used_codes": 512}))
    (tmp_path / "1" / "eval").mkdir()
    fid = {"mean": 0.0461, "ci95": 0.0, "n": 1, "values": [0.0461]}
    (tmp_path / "1" / "eval" / "metrics.json").write_text(
        json.dumps({"results": {"reconstruction": {"Real": {"fid": {"mean": 0.0}}, "MotionGPT": {"fid": fid}}}})
    )
    assert sweep_report_main([str(tmp_path)]) == 0
    with open(tmp_path / "sweep_report.csv") as f:
        rows = {r["quantizer"]: (r["split_used_codes"], r["fid"]) for r in csv.DictReader(f)}
    assert rows == {"fsq": ("512", ""), "ema": ("", "0.0461")}
    markdown = (tmp_path / "sweep_report.md").read_text()
    assert "used codes (train split)" in markdown and "| fsq | 50.0 | 1.0 | 1.00 | 9.0 | 9 | - | 512 |" in markdown
    assert "| ema | 50.0 | 1.0 | 1.00 | 9.0 | 9 | 0.046 | - |" in markdown
    (tmp_path / "1" / "eval" / "metrics.json").write_text("{}")
    assert sweep_report_main([str(tmp_path)]) == 2


def test_code_usage_counts_every_code_of_the_split(tmp_path):
    import numpy as np
    from vq_testing import compose_vqvae

    from data_pipelines.sweep_code_usage import main as code_usage_main
    from data_pipelines.sweep_code_usage import split_features
    from mgpt.train.run import run
    from mgpt.vq.checkpoint import load_tokenizer

    shards = procedural_shards(tmp_path, num_motions=24)
    small = [o for o in SMALL_VQ if "codebook_size" not in o]
    cfg = compose_vqvae(
        shards,
        [
            *small,
            "model/codes=fsq-512",
            "data.batch_size=4",
            "trainer.max_steps=2",
            "trainer.val_every_steps=2",
            "trainer.checkpoint_every_steps=2",
        ],
    )
    run(cfg, tmp_path / "sweep" / "0")
    _fake_run(tmp_path / "sweep" / "1", 512, None)  # no checkpoint: skipped
    assert code_usage_main([str(tmp_path / "sweep"), "--shards", str(shards)]) == 0
    usage = json.loads((tmp_path / "sweep" / "0" / "code_usage.json").read_text())
    features = split_features(shards, "train")
    codes = np.concatenate(load_tokenizer(tmp_path / "sweep" / "0").encode_features(features))
    assert usage["split"] == "train" and usage["codebook_size"] == 512 and usage["motions"] == len(features)
    assert usage["codes"] == len(codes) and usage["used_codes"] == len(np.unique(codes))
    assert not (tmp_path / "sweep" / "1" / "code_usage.json").exists()
    assert code_usage_main([str(tmp_path / "sweep"), "--shards", str(shards), "--split", "nope"]) == 2
