"""The README's first command at an even smaller size: every stage runs and the report is written,
then `mgpt generate` works on the exported bundle."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from mgpt.cli import main as mgpt_main

REPO = Path(__file__).resolve().parents[1]

SMOKE = {
    "N": "120",
    "VQ_STEPS": "20",
    "PRETRAIN_STEPS": "20",
    "INSTRUCT_STEPS": "20",
    "EVALUATOR_STEPS": "20",
    "REPLICATIONS": "2",
    "PROGRESS": "false",
    "OMP_NUM_THREADS": "1",  # the script's two threads would compete with the other test worker
    "EVAL_SIZES": "--group-size 8 --diversity-pairs 10 --mm-captions 4 --mm-generations 3 --mm-pairs 2",
}


@pytest.mark.slow
@pytest.mark.timeout(600)  # 90 s on 2 idle cores; several times that when the cores are shared
def test_quickstart_pipeline_writes_its_report_and_the_bundle_serves(tmp_path, capsys):
    env = {k: v for k, v in os.environ.items() if k not in ("MASTER_PORT", "LOCAL_RANK", "RANK", "WORLD_SIZE")}
    env.update(SMOKE, OUT=str(tmp_path / "qs"), PATH=f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}")
    proc = subprocess.run(
        ["bash", "launch/quickstart.sh"], cwd=REPO, env=env, capture_output=True, text=True, timeout=540
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    report = (tmp_path / "qs" / "report" / "README.md").read_text()
    assert "## Table 2" in report and "| Real |" in report and "## Table 8" in report
    # The paper protocol is the quickstart's default: every table's caption names it.
    assert report.count("*Protocol: paper (") == report.count("| Methods |") >= 7
    gifs = sorted((tmp_path / "qs" / "report" / "media").glob("t2m_*.gif"))
    assert len(gifs) == 6 and all(f"media/{g.name}" in report for g in gifs)
    assert Image.open(gifs[0]).n_frames > 1
    assert report.count("\n| 0") >= 1  # captioned test motions

    # The verb in this process: the script above already ran the `mgpt` console script (`mgpt export`),
    # and one more process start would only load torch and transformers again.
    wave = tmp_path / "wave.gif"
    code = mgpt_main(
        [
            "generate",
            "a person waves the right hand",
            "--seconds",
            "2",
            "--model",
            str(tmp_path / "qs" / "bundle"),
            "-o",
            str(wave),
        ]
    )
    assert code == 0, capsys.readouterr().err[-2000:]
    assert Image.open(wave).n_frames == 40  # 2 s at 20 fps
