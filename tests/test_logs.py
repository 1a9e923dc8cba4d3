"""Logs written to a file: each line once, no terminal escape codes or carriage returns, progress
as plain periodic lines counted in steps of max_steps, and one start-up block with the batch
arithmetic."""

from __future__ import annotations

import collections
import io
import os
import re
import subprocess
import sys
from pathlib import Path

from vq_testing import SMALL_VQ, procedural_shards

from mgpt.progress import PlainProgress, clock, progress

REPO = Path(__file__).resolve().parents[1]


def _repeated_lines(text: str) -> list[str]:
    counts = collections.Counter(line for line in text.splitlines() if line.strip())
    return [line for line, n in counts.items() if n > 1]


def test_a_run_logged_to_a_file_has_each_line_once_and_no_escape_codes(tmp_path):
    shards = procedural_shards(tmp_path / "data", num_motions=40)
    log = tmp_path / "train.log"
    env = {**os.environ, "MGPT_PROGRESS_EVERY_S": "0", "OMP_NUM_THREADS": "1"}
    with open(log, "w") as out:  # stdout and stderr a file, as under SLURM or `> log 2>&1`
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "mgpt.train.app",
                "stage=vqvae",
                f"data.shards={shards}",
                *SMALL_VQ,
                "data.batch_size=8",
                "data.num_workers=0",
                "trainer=cpu",
                "trainer.max_steps=4",
                "trainer.val_every_steps=2",
                "trainer.log_every_steps=2",
                "trainer.checkpoint_every_steps=0",
                f"hydra.run.dir={tmp_path / 'run'}",
            ],
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=tmp_path,
            env=env,
            timeout=180,
        )
    text = log.read_text()
    assert done.returncode == 0, text[-3000:]
    assert "\x1b" not in text and "\r" not in text
    assert _repeated_lines(text) == []
    assert text.count("Seed set to 0") == 1
    assert "Epoch 0/-2" not in text
    # The end-of-run checkpoint: neither Lightning's default-weights_only notice nor DCP's
    # single-process warning, both true of every save and read as alarms.
    assert "`weights_only` was not set" not in text
    assert "torch.distributed is disabled" not in text
    # Library notices unrelated to the run: Lightning's cloud-logger tip, its LeafSpec deprecation.
    assert "LeafSpec" not in text
    assert "litlogger" not in text
    steps = [int(m) for m in re.findall(r"^train: (\d+)/4 \(", text, flags=re.M)]
    assert steps and steps == sorted(steps) and steps[-1] == 4
    assert re.search(r"^validation at step 2: 1/1 \(100%\)", text, flags=re.M)
    block = text[text.index("mgpt-train run:") :]
    for row in (
        "stage: vqvae",
        "model: VQVAETask, ",
        "data: ",
        "devices: 1 cpu device(s) x 1 node(s) = world size 1",
        "batch: data.batch_size=8 (global) -> global batch 8 = 8 per device x 1 device(s) x 1 accumulation",
        "precision: 32-true",
        "loader workers: 0 per training process (data.num_workers)",
        f"run folder: {tmp_path / 'run'}",
    ):
        assert f"\n  {row}" in block, row
    # The job's own log file (Hydra's) holds the same lines once too.
    assert _repeated_lines((tmp_path / "run" / "app.log").read_text()) == []


def test_plain_progress_prints_counts_rate_and_eta():
    stream = io.StringIO()
    bar = PlainProgress(total=10, desc="build_token_shards", unit="shards", stream=stream, every=0)
    bar.started -= 4.0  # as if 4 s had passed
    bar.update(4)
    bar.close()
    first, last = stream.getvalue().splitlines()
    assert first.startswith("build_token_shards: 4/10 (40%) 1.0 shards/s, elapsed 0:00:04, ETA 0:00:06")
    assert last.startswith("build_token_shards: 4/10 (40%)")
    assert clock(3725) == "1:02:05"


def test_a_short_loop_without_leave_prints_nothing_and_a_long_one_prints_periodically(capsys, monkeypatch):
    monkeypatch.setenv("MGPT_PROGRESS_EVERY_S", "3600")
    assert list(progress(range(5), desc="quick", leave=False)) == list(range(5))
    assert capsys.readouterr().err == ""  # pytest's stderr is not a terminal: the plain mode
    monkeypatch.setenv("MGPT_PROGRESS_EVERY_S", "0")
    assert sum(progress(range(3), desc="slow", unit="motions", leave=False)) == 3
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("slow: 1/3 (33%)") and lines[-1].startswith("slow: 3/3 (100%)")
    assert all("\r" not in line and "\x1b" not in line for line in lines)


def test_the_terminal_bar_counts_optimizer_steps_of_max_steps(capsys):
    import lightning as L
    from lightning.pytorch.demos.boring_classes import BoringModel

    from mgpt.train.progress import StepProgressBar

    # BoringModel's epoch is 64 batches; 2 accumulated batches per step: 6 steps take 12 batches.
    trainer = L.Trainer(
        max_steps=6,
        max_epochs=-1,
        accumulate_grad_batches=2,
        callbacks=[StepProgressBar()],
        logger=False,
        enable_checkpointing=False,
        enable_model_summary=False,
        accelerator="cpu",
        limit_val_batches=0,
    )
    trainer.fit(BoringModel())
    shown = capsys.readouterr().out.replace("\r", "\n")
    assert "train steps: 100%" in shown and "6/6" in shown
    assert "Epoch 0/" not in shown and "/64" not in shown
