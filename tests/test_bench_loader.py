"""benchmarks/bench_loader.py runs end to end at tiny size for the LM stages' loaders (the
tokenizer's runs in tests/test_gpu_check.py), and says which worker count it ran with."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_lm_stage_loaders_are_measured_against_their_baselines(tmp_path):
    done = subprocess.run(
        [
            sys.executable,
            "benchmarks/bench_loader.py",
            "--motions=40",
            "--stages=pretrain,instruct",
            "--repeats=1",
            "--steady-batches=2",
            f"--work-dir={tmp_path}",
        ],
        cwd=REPO,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.strip().splitlines()
    assert re.search(r"^load_average=\S+ workers=\d+ \((--workers|the stages' automatic)", lines[-2])
    name, _, fields = lines[-1].partition(": ")
    values = dict(field.split("=") for field in fields.split())
    assert name == "bench_loader"
    for stage in ("pretrain", "instruct"):
        for key in ("first_batch_speedup", "steady_ratio", "steady_ratio_same_collate", "first_pass_ratio"):
            assert float(values[f"{stage}_{key}"]) > 0, (stage, key)
        assert float(values[f"{stage}_samples_per_s"]) > 0
    for kind in ("stage", "eager", "same_collate"):
        assert re.search(rf"^pretrain +{kind} *: first batch", done.stdout, flags=re.M), kind
