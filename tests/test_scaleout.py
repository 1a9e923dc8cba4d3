"""Scale-out on the real stages, through `mgpt-train` as a subprocess (CPU, gloo, 2 ranks):
SIGKILL + resume=auto is bitwise exact, a 2-rank LM checkpoint resumes on 1 rank, uneven shards do
not hang, a local-launcher multirun feeds the sweep report, the sbatch dry-run renders, SIGUSR1
saves and exits, and W&B falls back to offline (on the resumed run)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from dist_testing import free_port
from lm_stage_fakes import tiny_token_set
from torch.distributed.checkpoint.format_utils import dcp_to_torch_save
from vq_testing import SMALL_VQ, procedural_shards

from mgpt.checkpoint.folders import is_complete, latest_checkpoint, list_checkpoints

REPO = Path(__file__).resolve().parents[1]
RUN_TIMEOUT = 150  # a hang (a rank waiting in a collective) fails the test instead of stalling CI
QUIET = ["trainer.enable_progress_bar=false", "data.num_workers=0", "trainer.log_every_steps=1"]
DDP2 = ["trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2"]
# 22 procedural motions in 3 shards per split: train 23 motions in shards of 7, 8, 8; val holds one
# motion (a second rank would get none), so runs validate on the test split: 5 motions in shards of
# 1, 2, 2, i.e. 3 and 2 per rank.
VQ_RUN = ["stage=vqvae", *SMALL_VQ, *QUIET, "data.batch_size=2", "data.val_split=test", "optim.warmup_steps=1"]


def _train_cli() -> list[str]:
    script = Path(sys.executable).with_name("mgpt-train")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "mgpt.train.app"]


def _env(**extra: str) -> dict[str, str]:
    # Launcher variables of an outer run would make the child join the wrong process group (or,
    # under SLURM, requeue the CI job on SIGUSR1).
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("MASTER_PORT", "LOCAL_RANK", "RANK", "WORLD_SIZE") and not k.startswith(("SLURM_", "SUBMITIT_"))
    }
    env.update(OMP_NUM_THREADS="1", WANDB_MODE="disabled", MASTER_PORT=str(free_port()), **extra)
    return env


def _start(run_dir: Path, overrides: list[str], env: dict[str, str] | None = None) -> subprocess.Popen:
    # Output to a file (a pipe nobody reads while the test waits could fill and stall the run). A
    # session of its own: SIGKILL to the group reaches rank 1, which Lightning starts as a child.
    with open(_log(run_dir), "a") as log:  # the child keeps its own copy of the file descriptor
        return subprocess.Popen(
            [*_train_cli(), *overrides, f"hydra.run.dir={run_dir}"],
            cwd=run_dir.parent,
            env=env or _env(),
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )


def _log(run_dir: Path) -> Path:
    return run_dir.with_name(run_dir.name + ".log")


def _output(run_dir: Path) -> str:
    return _log(run_dir).read_text()[-4000:]


def _train(run_dir: Path, overrides: list[str], env: dict[str, str] | None = None) -> dict:
    proc = _start(run_dir, overrides, env)
    try:
        proc.wait(timeout=RUN_TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        pytest.fail(f"mgpt-train did not finish in {RUN_TIMEOUT} s:\n{_output(run_dir)}")
    assert proc.returncode == 0, _output(run_dir)
    return json.loads((run_dir / "metrics.json").read_text())


def _weights(ckpt: Path, out: Path) -> dict[str, torch.Tensor]:
    dcp_to_torch_save(str(ckpt), str(out))
    return torch.load(out, weights_only=True)["model"]


def _assert_run_folder(run_dir: Path, *in_command: str) -> None:
    info = json.loads((run_dir / "run.json").read_text())
    assert info["git_revision"] and info["command"][0] in ("mgpt-train", "app.py"), info["command"]
    assert all(word in info["command"] for word in in_command), info["command"]
    assert "\nstage: " in "\n" + (run_dir / "config.yaml").read_text()


@pytest.fixture(scope="module")
def motion_shards(tmp_path_factory) -> Path:
    return procedural_shards(tmp_path_factory.mktemp("motions"), 22, shards_per_split=3)


@pytest.fixture(scope="module")
def vq_reference(motion_shards, tmp_path_factory) -> Path:
    """The uninterrupted 2-rank run: 8 steps, a checkpoint every 2."""
    run_dir = tmp_path_factory.mktemp("vq") / "reference"
    run_dir.mkdir()
    summary = _train(
        run_dir,
        [
            *VQ_RUN,
            *DDP2,
            f"data.shards={motion_shards}",
            "trainer.max_steps=8",
            "trainer.val_every_steps=4",
            "trainer.checkpoint_every_steps=2",
        ],
    )
    assert summary["steps"] == 8
    return run_dir


def test_sigkill_then_resume_auto_is_bitwise_exact_on_two_ranks(motion_shards, vq_reference, tmp_path):
    run_dir = tmp_path / "killed"
    run_dir.mkdir()
    # Two loader workers here, none in the reference: the data stream must not depend on them.
    overrides = [
        *VQ_RUN,
        *DDP2,
        f"data.shards={motion_shards}",
        "trainer.max_steps=8",
        "trainer.val_every_steps=4",
        "trainer.checkpoint_every_steps=2",
        "resume=auto",
        "data.num_workers=2",
    ]
    proc = _start(run_dir, overrides)
    deadline = time.monotonic() + RUN_TIMEOUT
    while not is_complete(run_dir / "checkpoints" / "step-00000002"):
        assert proc.poll() is None, _output(run_dir)
        assert time.monotonic() < deadline, "no checkpoint at step 2"
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    interrupted_at = latest_checkpoint(run_dir / "checkpoints")
    assert interrupted_at.name < "step-00000008"  # killed mid-run, not after the end
    summary = _train(run_dir, overrides)
    assert summary["steps"] == 8 and summary["resumed_from"] == str(interrupted_at)
    ref = _weights(vq_reference / "checkpoints" / "step-00000008", tmp_path / "ref.pt")
    got = _weights(run_dir / "checkpoints" / "step-00000008", tmp_path / "got.pt")
    assert ref.keys() == got.keys() and any("ema" in k for k in ref)  # the EMA codebook is compared too
    for key in ref:
        assert torch.equal(ref[key], got[key]), key
    _assert_run_folder(run_dir)


def test_uneven_shards_and_validation_shares_do_not_hang(motion_shards, vq_reference):
    """The reference run trained on 3 unequal shards (an odd total) and validated 3 and 2 motions
    on its 2 ranks; it finished inside RUN_TIMEOUT (a rank stuck in a collective would not)."""
    splits = json.loads((motion_shards / "manifest.json").read_text())["splits"]
    for split in ("train", "test"):
        sizes = [s["samples"] for s in splits[split]["shards"]]
        assert len(sizes) == 3 and len(set(sizes)) > 1 and sum(sizes) % 2 == 1, (split, sizes)
    metrics = json.loads((vq_reference / "metrics.json").read_text())
    assert metrics["steps"] == 8 and metrics["metrics"]["val/mpjpe"] > 0
    # checkpoints every 2 steps, keep-last-3
    assert [p.name for p in list_checkpoints(vq_reference / "checkpoints")] == [
        "step-00000004",
        "step-00000006",
        "step-00000008",
    ]
    _assert_run_folder(vq_reference)


def test_two_rank_lm_checkpoint_resumes_on_one_rank(tmp_path):
    tokens = tiny_token_set(tmp_path / "tokens", train=8, val=3)
    lm = [
        "stage=pretrain",
        "model/lm=tiny",
        f"data.shards={tokens}",
        "data.batch_size=4",
        *QUIET,
        "optim.warmup_steps=0",
        "model.lm.text_vocab_size=300",
        "trainer.val_every_steps=100",
        "trainer.limit_val_batches=2",
    ]
    two = tmp_path / "two_ranks"
    two.mkdir()
    assert _train(two, [*lm, *DDP2, "trainer.max_steps=2"])["steps"] == 2
    ckpt = two / "checkpoints" / "step-00000002"
    assert len(list(ckpt.glob("*.distcp"))) == 2  # each rank wrote its part
    one = tmp_path / "one_rank"
    one.mkdir()
    summary = _train(one, [*lm, "trainer=cpu", "trainer.max_steps=3", f"resume={ckpt}"])
    assert summary["steps"] == 3 and summary["resumed_from"] == str(ckpt)
    assert summary["metrics"]["train/loss"] > 0
    # The data position is one global count. The LM stages count data.batch_size per device: 2 steps
    # of 4 x 2 ranks before, one more batch of 4 on one rank after.
    state = torch.load(one / "checkpoints" / "step-00000003" / "trainer_state.pt", weights_only=True)
    assert state["StageDataModule"]["consumed"] == 2 * 8 + 4, sorted(state)
    _assert_run_folder(one)


def test_local_launcher_multirun_produces_two_runs_and_the_report(motion_shards, tmp_path):
    sweep = tmp_path / "sweep"
    overrides = [
        *VQ_RUN,
        f"data.shards={motion_shards}",
        "model.vq.codebook_size=16,32",
        "trainer.max_steps=2",
        "trainer.val_every_steps=2",
        "trainer.checkpoint_every_steps=0",
        "hydra/launcher=local",
        f"hydra.sweep.dir={sweep}",
    ]
    done = subprocess.run(
        [*_train_cli(), "--multirun", *overrides],
        cwd=tmp_path,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    runs = sorted(p for p in sweep.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert [p.name for p in runs] == ["0", "1"]
    assert (sweep / ".submitit").is_dir()  # the jobs went through submitit, not the basic launcher
    for run_dir, k in zip(runs, (16, 32), strict=True):
        # The job's own command (submitit's argv is `_submit.py <folder>`), with its value of K.
        _assert_run_folder(run_dir, f"model.vq.codebook_size={k}", f"hydra.run.dir={run_dir}")
    report = subprocess.run(
        [sys.executable, "-m", "data_pipelines.sweep_report", str(sweep)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert report.returncode == 0, report.stderr
    markdown = (sweep / "sweep_report.md").read_text()
    assert "| 0 | model.vq.codebook_size=16 | 16 |" in markdown
    assert "| 1 | model.vq.codebook_size=32 | 32 |" in markdown


@pytest.mark.parametrize("nodes", [1, 8])
def test_sbatch_dry_run_renders_a_valid_script(nodes, tmp_path):
    overrides = ["stage=pretrain", "recipe=paper-base", "model.lm.pretrained=/models/flan-t5-base"]
    done = subprocess.run(
        [
            sys.executable,
            str(REPO / "launch" / "submit.py"),
            "--nodes",
            str(nodes),
            "--time",
            "12:00:00",
            "--run-dir",
            "runs/big run",
            "--dry-run",
            "--",
            *overrides,
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 0, done.stderr
    script = tmp_path / "job.sbatch"
    script.write_text(done.stdout)
    assert subprocess.run(["bash", "-n", str(script)], capture_output=True).returncode == 0
    lines = done.stdout.splitlines()
    sbatch = dict(
        line[len("#SBATCH ") :].split("=", 1) for line in lines if line.startswith("#SBATCH --") and "=" in line
    )
    assert sbatch["--nodes"] == str(nodes) and sbatch["--ntasks-per-node"] == "8" and sbatch["--gpus-per-node"] == "8"
    assert sbatch["--time"] == "12:00:00" and sbatch["--signal"] == "USR1@120" and "#SBATCH --requeue" in lines
    (srun,) = [line for line in lines if line.startswith("srun ")]
    words = srun.split()
    assert words[words.index("--kill-on-bad-exit=1") + 1] == "mgpt-train"
    assert all(o in words for o in overrides) and "trainer=ddp" in words and words[-1] == "resume=auto"
    assert "hydra.run.dir='runs/big run'" in srun  # quoted: the fixed run folder requeues find


def test_sigusr1_saves_exits_cleanly_and_resume_auto_continues_and_wandb_falls_back_offline(motion_shards, tmp_path):
    """SIGUSR1 saves and exits 0; resume=auto continues from that checkpoint. The resumed run also
    logs to W&B without an API key or ~/.netrc: it falls back to offline, promptly."""
    run_dir = tmp_path / "preempted"
    run_dir.mkdir()
    overrides = [
        *VQ_RUN,
        "trainer=cpu",
        f"data.shards={motion_shards}",
        "trainer.val_every_steps=1000",
        "trainer.checkpoint_every_steps=0",
        "resume=auto",
    ]
    proc = _start(run_dir, [*overrides, "trainer.max_steps=400"])
    deadline = time.monotonic() + RUN_TIMEOUT
    # The pictures of the step-1 validation: training runs, so the preemption handler is installed.
    while not (run_dir / "media").is_dir() or not any((run_dir / "media").iterdir()):
        assert proc.poll() is None, _output(run_dir)
        assert time.monotonic() < deadline, "training did not start"
        time.sleep(0.05)
    proc.send_signal(signal.SIGUSR1)
    proc.wait(timeout=RUN_TIMEOUT)
    out = _log(run_dir).read_text()
    assert proc.returncode == 0, out[-4000:]
    assert "preempted (signal" in out and "scontrol" not in out  # no SLURM, no requeue
    saved = latest_checkpoint(run_dir / "checkpoints")
    stopped_at = json.loads((run_dir / "metrics.json").read_text())["steps"]
    assert saved.name == f"step-{stopped_at:08d}" and 1 <= stopped_at < 400
    assert not (run_dir / "wandb").exists()

    env = _env(HOME=str(tmp_path))  # no ~/.netrc
    for name in ("WANDB_MODE", "WANDB_API_KEY"):
        env.pop(name, None)
    started = time.monotonic()
    summary = _train(run_dir, [*overrides, f"trainer.max_steps={stopped_at + 2}", "logger.kind=wandb"], env=env)
    assert time.monotonic() - started < 60
    assert summary["resumed_from"] == str(saved) and summary["steps"] == stopped_at + 2
    assert list((run_dir / "wandb").glob("offline-run-*"))
