"""Builds are safe to run twice at once and to kill at any moment: two motion-shard builds on one
--out end with one complete, byte-correct set (or one refuses); SIGKILL at random points of an
--overwrite build leaves the old set, verified, or the new one, never a damaged set; a held lock
makes every builder refuse with a message."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from lm_stage_fakes import tiny_token_set

from data_pipelines import build_procedural
from data_pipelines.build_motion_shards import main as build_cli
from mgpt.data import build_output
from mgpt.data.build_output import BuildLock, StagedOutput
from mgpt.data.integrity import ShardSetError, verify_shard_set
from mgpt.data.loader import ShardSet
from mgpt.data.procedural import ProceduralConfig, build_folder
from mgpt.data.shards import ShardBuildError
from mgpt.stages.pair_shards import build_pairs, write_pair_shards
from mgpt.stages.token_data import TokenDataError, load_token_split

# Forked builders start at once (no interpreter start-up or imports between them and the kill).
FORK = multiprocessing.get_context("fork")
KILL_SEEDS = range(8)


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("raw")
    build_folder(ProceduralConfig(num_motions=60, workers=1), root / "raw")
    return root / "raw"


def _args(source: Path, out: Path, seed: int, *extra: str) -> list[str]:
    return [
        "--kind",
        "humanml3d",
        "--source",
        str(source),
        "--out",
        str(out),
        "--shards-per-split",
        "4",
        "--seed",
        str(seed),
        *extra,
    ]


def _contents(out: Path) -> dict[str, bytes]:
    """Every file of a set; the manifest without its command line (which names --out)."""
    files = {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    manifest = json.loads(files.pop("manifest.json"))
    manifest.pop("command")
    files["manifest.json"] = json.dumps(manifest, sort_keys=True).encode()
    return files


@pytest.fixture(scope="module")
def references(source, tmp_path_factory) -> dict[int, dict[str, bytes]]:
    """The sets of two seeds (different shuffles: different bytes), built one at a time."""
    root = tmp_path_factory.mktemp("refs")
    for seed in (0, 1):
        assert build_cli(_args(source, root / str(seed), seed)) == 0
    refs = {seed: _contents(root / str(seed)) for seed in (0, 1)}
    assert refs[0]["train/shard-000000.tar"] != refs[1]["train/shard-000000.tar"]
    return refs


def _run(argv: list[str]) -> None:
    os._exit(build_cli(argv))


def _fork(argv: list[str]):
    proc = FORK.Process(target=_run, args=(argv,))
    proc.start()
    return proc


@pytest.mark.parametrize("overwrite", [False, True])
def test_two_builds_at_once_leave_one_correct_set(overwrite, source, references, tmp_path, capfd):
    out = tmp_path / "out"
    if overwrite:
        assert build_cli(_args(source, out, 0)) == 0
    procs = [_fork(_args(source, out, 1, *(["--overwrite"] if overwrite else []))) for _ in range(2)]
    for proc in procs:
        proc.join(60)
    codes = sorted(p.exitcode for p in procs)
    err = capfd.readouterr().err
    assert codes in ([0, 0], [0, 2]), err
    if codes == [0, 2]:
        assert "another build is writing" in err or "already holds a shard set" in err, err
    assert _contents(out) == references[1]
    assert verify_shard_set(out)["problems"] == []
    assert not list(tmp_path.glob(".out.staging-*")) and not list(tmp_path.glob(".out.old-*"))


def test_sigkill_during_overwrite_leaves_the_old_set_or_the_new_one(source, references, tmp_path):
    out = tmp_path / "out"
    assert build_cli(_args(source, out, 0)) == 0
    started = time.perf_counter()
    proc = _fork(_args(source, out, 1, "--overwrite"))
    proc.join(60)
    full = time.perf_counter() - started
    assert proc.exitcode == 0 and _contents(out) == references[1]
    current, outcomes = 1, Counter()
    for seed in KILL_SEEDS:
        new = 1 - current
        proc = _fork(_args(source, out, new, "--overwrite"))
        time.sleep(np.random.default_rng(seed).uniform(0.0, 1.1 * full))
        os.kill(proc.pid, signal.SIGKILL)
        proc.join(60)
        if (out / "manifest.json").is_file():
            contents = _contents(out)
            assert contents in (references[current], references[new]), f"seed {seed}: a damaged set"
            assert verify_shard_set(out)["problems"] == []
            finished = contents == references[new]
            outcomes["new" if finished else "old"] += 1
            current = new if finished else current
        else:  # allowed by the contract; with an atomic swap (Linux) it does not happen
            with pytest.raises(ShardSetError):
                ShardSet(out)
            outcomes["none"] += 1
            assert build_cli(_args(source, out, current)) == 0
    print(f"kill outcomes: {dict(outcomes)} (one build takes {full:.2f} s)")
    assert outcomes["old"] >= 1, outcomes  # some kills did land inside a build
    assert build_cli(_args(source, out, 1 - current, "--overwrite")) == 0  # leftovers are cleared, the lock free
    assert not list(tmp_path.glob(".out.staging-*")) and not list(tmp_path.glob(".out.old-*"))


def test_without_an_atomic_swap_a_kill_between_the_renames_is_repaired(source, references, tmp_path, monkeypatch):
    """Where the file system cannot swap (NFS), the old set is moved aside first; a build killed
    before the new one is in place leaves no set, and the next build puts the old one back."""
    out = tmp_path / "out"
    assert build_cli(_args(source, out, 0)) == 0
    monkeypatch.setattr(build_output, "exchange", lambda a, b: False)
    real_rename = Path.rename

    def killed_at_second_rename(self, target):
        if Path(target) == out and ".staging-" in self.name:
            raise KeyboardInterrupt("killed")
        return real_rename(self, target)

    monkeypatch.setattr(Path, "rename", killed_at_second_rename)
    with pytest.raises(KeyboardInterrupt):
        build_cli(_args(source, out, 1, "--overwrite"))
    monkeypatch.setattr(Path, "rename", real_rename)
    assert not out.exists() and len(list(tmp_path.glob(".out.old-*"))) == 1
    with StagedOutput(out, True, ShardBuildError):
        assert _contents(out) == references[0]  # the old set is back before anything else happens
    assert build_cli(_args(source, out, 1, "--overwrite")) == 0 and _contents(out) == references[1]


def test_a_held_lock_makes_every_builder_refuse(source, tmp_path, capsys):
    out = tmp_path / "out"
    with BuildLock(out, ShardBuildError):
        assert build_cli(_args(source, out, 0)) == 2
        err = capsys.readouterr().err
        assert f"another build is writing {out} (process {os.getpid()}" in err and len(err.splitlines()) == 1
        assert build_procedural.main(["--out", str(out), "--num-motions", "3", "--workers", "1"]) == 2
        assert "another build is writing" in capsys.readouterr().err
        items = load_token_split(tiny_token_set(tmp_path / "tok"), "train")
        with pytest.raises(TokenDataError, match="another build is writing"):
            write_pair_shards({"train": build_pairs(items, 32, 0, 1)}, out, seed=0)
    assert not out.exists()


def test_a_folder_of_other_files_is_never_replaced(source, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert build_cli(_args(source, out, 0, "--overwrite")) == 2
    assert "holds no shard set (no manifest.json; found notes.txt)" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine"
