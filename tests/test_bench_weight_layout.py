"""benchmarks/bench_weight_layout.py runs at tiny size and prints every layout's rate."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_every_layout_is_timed():
    done = subprocess.run(
        [
            sys.executable,
            "benchmarks/bench_weight_layout.py",
            "--d-model=32",
            "--d-ff=64",
            "--matrices=2",
            "--repeats=2",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    name, _, fields = done.stdout.strip().splitlines()[-1].partition(": ")
    values = {key: float(value) for key, value in (field.split("=") for field in fields.split())}
    assert name == "bench_weight_layout"
    layouts = ("ffn_in_linear", "ffn_in_input_major", "qkv_separate", "qkv_fused_input_major", "ffn_out_linear")
    assert all(values[f"{layout}_gbps"] > 0 for layout in layouts)
    assert values["transpose_copy_ms_per_mb"] > 0 and values["copy_ms_per_mb"] > 0
