"""benchmarks/gpu_check.sh runs end to end at tiny size on CPU, so it is ready the day a GPU is lent."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_gpu_check_smoke_prints_one_json_line_of_positive_readings():
    env = {**os.environ, "PYTHON": sys.executable}
    done = subprocess.run(
        ["bash", "benchmarks/gpu_check.sh", "--smoke"], cwd=REPO, env=env, capture_output=True, text=True, timeout=180
    )
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 1, done.stdout
    result = json.loads(lines[0])
    assert result["smoke"] is True and result["card"] == "cpu"
    for key in (
        "vq_windows_per_s",
        "lm_samples_per_s",
        "fps_b1",
        "fps_b4",
        "ratio_b1",
        "paper_fps",
        "paper_fps_generate",
        "loader_samples_per_s",
        "lm_loader_samples_per_s",
        "loader_feeds_lm",
    ):
        assert result[key] > 0, key
